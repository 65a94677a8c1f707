//! The tables the documents show, each rendered from named results.
//!
//! A view is `TABLE RESULT...`: the table's kind and the results
//! ([`super::Record`]) it reads, in order. Every table is Markdown and
//! ends with a newline.

use super::Record;
use crate::eval::agreement::Summary;
use crate::eval::frontier::{Curve, FrontierReport, Point};
use crate::firmware::{FirmwareReport, FirmwareRun};
use anyhow::{bail, Context, Result};
use std::collections::BTreeMap;
use std::fmt::Write;

/// The physics baselines: the best of them is what a learned map must beat.
const PHYSICS: [&str; 4] = ["cv", "ca", "cm", "cy"];

/// Instructions a second the rate is read at: 480 MHz, one instruction a cycle.
const INSTRUCTIONS_PER_SECOND: f64 = 480e6;

/// The table a view names, from `records`.
pub fn render(view: &str, records: &BTreeMap<String, Record>) -> Result<String> {
    let mut words = view.split_whitespace();
    let table = words.next().context("an empty view")?;
    let names: Vec<&str> = words.collect();
    if names.is_empty() {
        bail!("`{table}` names no result");
    }
    let output = |name: &str| {
        records
            .get(name)
            .map(|r| &r.output)
            .with_context(|| format!("results/{name}.json is missing (scripts/results.sh records it)"))
    };
    let frontiers = || -> Result<Vec<(&str, FrontierReport)>> {
        names
            .iter()
            .map(|&n| {
                Ok((
                    n,
                    serde_json::from_value(output(n)?.clone()).with_context(|| format!("{n}: no frontier"))?,
                ))
            })
            .collect()
    };
    match table {
        "budgets" => Ok(budgets(&single(frontiers()?)?)),
        "targets" => Ok(targets(&single(frontiers()?)?)),
        "best-case-by-source" => Ok(best_case_by_source(&frontiers()?)),
        "ratio-by-source" => Ok(ratio_by_source(&frontiers()?)),
        "firmware" | "layers" => {
            let report: FirmwareReport = serde_json::from_value(output(names[0])?.clone())
                .with_context(|| format!("{}: no firmware report", names[0]))?;
            Ok(if table == "firmware" {
                firmware(&report)
            } else {
                layers(&report)
            })
        }
        "agreement" => {
            let rows = names
                .iter()
                .map(|&n| {
                    let summary = output(n)?
                        .get("agreement")
                        .cloned()
                        .with_context(|| format!("{n}: no agreement"))?;
                    Ok((n, serde_json::from_value::<Summary>(summary)?))
                })
                .collect::<Result<Vec<_>>>()?;
            Ok(agreement(&rows))
        }
        other => bail!(
            "no table `{other}` (budgets, targets, best-case-by-source, ratio-by-source, firmware, layers, agreement)"
        ),
    }
}

fn single<T>(mut v: Vec<(&str, T)>) -> Result<T> {
    match v.len() {
        1 => Ok(v.remove(0).1),
        n => bail!("this table reads one frontier, not {n}"),
    }
}

/// How a method is named in the tables; the kernel's rows in bold.
fn label(method: &str) -> String {
    match method {
        "int8" => "**INT8** (the kernel)".into(),
        "int8+cm" => "**INT8+CM** (the kernel, physics floor)".into(),
        "oracle" => "seen-future oracle (a yardstick)".into(),
        "oracle+rate" => "oracle told each scene's arrival rate".into(),
        m => m.to_uppercase(),
    }
}

fn is_kernel(method: &str) -> bool {
    method.starts_with("int8")
}

fn bold_if(yes: bool, s: String) -> String {
    if yes {
        format!("**{s}**")
    } else {
        s
    }
}

fn header(first: &str, columns: impl IntoIterator<Item = String>) -> String {
    let columns: Vec<String> = columns.into_iter().collect();
    format!(
        "| {first} | {} |\n| --- |{}\n",
        columns.join(" | "),
        " --- |".repeat(columns.len())
    )
}

fn budget_header(first: &str, report: &FrontierReport) -> String {
    header(first, report.budgets.iter().map(|b| format!("≤ {b}")))
}

fn sets_line(report: &FrontierReport) -> String {
    let t = &report.trivial;
    format!(
        "\n{} samples ({}) read, points chosen on {} samples ({}); the trivial map (every decided cell one code \
         below T) on the same samples: UR0.3 / 0.5 / 0.7 {:.1} / {:.1} / {:.1} %.\n",
        thousands(report.val.samples as u64),
        report.val.source,
        thousands(report.calib.samples as u64),
        report.calib.source,
        t.ur_03,
        t.ur_05,
        t.ur_07
    )
}

/// Lowest MR % within each aggressiveness budget, the point chosen on the
/// calibration set and read on the validation set: "MR (aggressiveness; UR0.5)".
fn budgets(report: &FrontierReport) -> String {
    let head = budget_header("method", report);
    point_rows(
        report,
        head,
        |c| &c.at_aggressiveness,
        |p| (p.val.mr, format!("({:.1}; {:.1})", p.val.aggressiveness, p.val.ur_05)),
    )
}

/// Lowest aggressiveness at each MR target, chosen on calibration, read on
/// validation: "aggressiveness (MR; UR0.5)".
fn targets(report: &FrontierReport) -> String {
    let head = header("method", report.mr_targets.iter().map(|t| format!("MR ≤ {t} %")));
    point_rows(
        report,
        head,
        |c| &c.at_mr,
        |p| {
            (
                p.val.aggressiveness,
                format!("(MR {:.2}; {:.1})", p.val.mr, p.val.ur_05),
            )
        },
    )
}

/// Under `head`, a row per curve of its chosen `points`, each cell the
/// figure `cell` picks (bold for the kernel) and its note.
fn point_rows(
    report: &FrontierReport,
    head: String,
    points: impl Fn(&Curve) -> &[Option<Point>],
    cell: impl Fn(&Point) -> (f64, String),
) -> String {
    let mut s = head;
    for c in &report.curves {
        let cells: Vec<String> = points(c)
            .iter()
            .map(|p| match p {
                Some(p) => {
                    let (figure, note) = cell(p);
                    format!("{} {note}", bold_if(is_kernel(&c.method), format!("{figure:.2}")))
                }
                None => "—".into(),
            })
            .collect();
        let _ = writeln!(s, "| {} | {} |", label(&c.method), cells.join(" | "));
    }
    s + &sets_line(report)
}

fn best_of(curves: &[Curve], methods: &[&str], budget: usize) -> Option<f64> {
    curves
        .iter()
        .filter(|c| methods.contains(&c.method.as_str()))
        .filter_map(|c| c.best_case_at_aggressiveness.get(budget).copied().flatten())
        .map(|b| b.mr)
        .min_by(f64::total_cmp)
}

/// A count with thousands separated by commas.
fn thousands(n: u64) -> String {
    let digits = n.to_string();
    let mut out = String::new();
    for (i, c) in digits.chars().enumerate() {
        if i > 0 && (digits.len() - i).is_multiple_of(3) {
            out.push(',');
        }
        out.push(c);
    }
    out
}

fn cell(v: Option<f64>) -> String {
    v.map_or("—".into(), |v| format!("{v:.2}"))
}

/// Per source: each method's best case on the report split (the lowest
/// MR % its own curve reaches within each budget), the best physics
/// baseline budget by budget, and the kernel's and the oracle's ratio to it.
fn best_case_by_source(frontiers: &[(&str, FrontierReport)]) -> String {
    const SHOWN: [&str; 6] = ["ci", "float", "int8", "float+cm", "int8+cm", "oracle"];
    let Some((_, first)) = frontiers.first() else {
        return String::new();
    };
    let mut s = budget_header("source: method (calibration / report samples)", first);
    for (name, f) in frontiers {
        let source = name.strip_prefix("real-").unwrap_or(name);
        let n = f.budgets.len();
        let physics: Vec<Option<f64>> = (0..n).map(|i| best_of(&f.curves, &PHYSICS, i)).collect();
        let row = |s: &mut String, label: &str, values: &[Option<f64>]| {
            let _ = writeln!(
                s,
                "| {label} | {} |",
                values.iter().map(|&v| cell(v)).collect::<Vec<_>>().join(" | ")
            );
        };
        row(
            &mut s,
            &format!(
                "{source} ({} / {} samples): best physics",
                f.calib.samples, f.val.samples
            ),
            &physics,
        );
        for method in SHOWN {
            let Some(c) = f.curves.iter().find(|c| c.method == method) else {
                continue;
            };
            let values: Vec<Option<f64>> = (0..n).map(|i| best_of(std::slice::from_ref(c), &[method], i)).collect();
            row(&mut s, &label(method), &values);
            if method == "int8+cm" || method == "oracle" {
                let ratios: Vec<String> = (0..n)
                    .map(|i| ratio_to_physics(f, method, i).map_or("—".into(), |r| format!("{r:.2}×")))
                    .collect();
                let _ = writeln!(s, "| {} ÷ best physics | {} |", label(method), ratios.join(" | "));
            }
        }
    }
    s
}

/// `method`'s best case at budget `i` as a multiple of the best physics
/// baseline's there; `None` where either has no point or physics misses nothing.
fn ratio_to_physics(f: &FrontierReport, method: &str, i: usize) -> Option<f64> {
    let c = f.curves.iter().find(|c| c.method == method)?;
    let v = best_of(std::slice::from_ref(c), &[method], i)?;
    let p = best_of(&f.curves, &PHYSICS, i).filter(|&p| p > 0.0)?;
    Some(v / p)
}

/// Per source, one row: the kernel's best case (with its floor) as a
/// multiple of the best physics baseline's at each budget, and in brackets
/// the seen-future oracle's: how far a map could go there.
fn ratio_by_source(frontiers: &[(&str, FrontierReport)]) -> String {
    let Some((_, first)) = frontiers.first() else {
        return String::new();
    };
    let mut s = budget_header("source (calibration / report samples)", first);
    for (name, f) in frontiers {
        let cells: Vec<String> = (0..f.budgets.len())
            .map(|i| {
                let r = |m| ratio_to_physics(f, m, i).map(|r| format!("{r:.2}×"));
                format!(
                    "{} ({})",
                    r("int8+cm").map_or("—".into(), |r| format!("**{r}**")),
                    r("oracle").unwrap_or("—".into())
                )
            })
            .collect();
        let _ = writeln!(
            s,
            "| {} ({} / {}) | {} |",
            name.strip_prefix("real-").unwrap_or(name),
            thousands(f.calib.samples as u64),
            thousands(f.val.samples as u64),
            cells.join(" | ")
        );
    }
    s
}

fn firmware_row(name: &str, run: &FirmwareRun, macs: u64) -> String {
    let m = &run.memory;
    let i = run.median_instructions as f64;
    format!(
        "| {name} | {} | {:.2} | {:.1} | {} | {} | {} | {} | {} ({:.1} KiB) |\n",
        thousands(run.median_instructions),
        i / macs.max(1) as f64,
        INSTRUCTIONS_PER_SECOND / i.max(1.0),
        thousands(m.text),
        thousands(m.rodata),
        thousands(m.bss),
        thousands(m.stack_peak),
        thousands(m.ram()),
        m.ram() as f64 / 1024.0
    )
}

/// Both firmwares: instructions per map (median over the scenes), per MAC,
/// the rate at 480 M instructions a second, sections and RAM in bytes.
fn firmware(r: &FirmwareReport) -> String {
    let mut s = header(
        "firmware",
        [
            "instructions per map",
            "per MAC",
            "maps/s at 480 M instr/s",
            ".text",
            ".rodata",
            ".bss",
            "peak stack",
            "RAM",
        ]
        .map(String::from),
    );
    s += &firmware_row("Rust", &r.rust, r.macs);
    if let Some(c) = &r.c {
        s += &firmware_row("C (`eomap-ffi`)", c, r.macs);
    }
    let _ = writeln!(
        s,
        "\n{} MACs a map; blob {} B; kernel workspace {} B; sections and RAM in bytes; {} scenes, every digest \
         equal to the host's: {}.",
        thousands(r.macs),
        thousands(r.blob_bytes as u64),
        thousands(r.workspace_bytes as u64),
        r.scenes,
        if r.all_equal { "yes" } else { "NO" }
    );
    s
}

/// The Rust firmware's layers on the first scene.
fn layers(r: &FirmwareReport) -> String {
    let mut s = header("#", ["layer", "instructions", "MACs", "per MAC"].map(String::from));
    for (i, l) in r.layers.iter().enumerate() {
        let per = if l.macs > 0 {
            format!("{:.2}", l.instructions as f64 / l.macs as f64)
        } else {
            "—".into()
        };
        let _ = writeln!(
            s,
            "| {i} | {} | {} | {} | {per} |",
            l.name,
            thousands(l.instructions),
            thousands(l.macs)
        );
    }
    let total: u64 = r.layers.iter().map(|l| l.instructions).sum();
    let _ = writeln!(
        s,
        "| | all | {} | {} | {:.2} |",
        thousands(total),
        thousands(r.macs),
        total as f64 / r.macs.max(1) as f64
    );
    s
}

/// int8 against float, one row per set.
fn agreement(rows: &[(&str, Summary)]) -> String {
    let mut s = header(
        "set",
        [
            "decided cells",
            "same code / within one %",
            "later %",
            "later by > 1 code %",
            "latest cell, codes",
            "ΔMR",
            "Δaggressiveness",
            "ΔUR0.5",
            "`check`",
        ]
        .map(String::from),
    );
    for (name, a) in rows {
        let _ = writeln!(
            s,
            "| {} | {} | {:.2} / {:.2} | {:.4} | {:.4} | {} | {:+.3} | {:+.3} | {:+.2} | {} |",
            name.strip_prefix("agreement-").unwrap_or(name),
            thousands(a.cells),
            a.within_codes_percent[0],
            a.within_codes_percent[1],
            a.later_percent,
            a.later_by_more_than_one_code_percent,
            a.most_later_codes,
            a.d_mr,
            a.d_aggressiveness,
            a.d_ur[1],
            match a.passed {
                Some(true) => "pass",
                Some(false) => "FAIL",
                None => "—",
            }
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::thousands;

    #[test]
    fn thousands_are_separated() {
        assert_eq!(thousands(0), "0");
        assert_eq!(thousands(999), "999");
        assert_eq!(thousands(1000), "1,000");
        assert_eq!(thousands(60_549_200), "60,549,200");
    }
}
