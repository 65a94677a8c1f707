//! The tables `eomap frontier` prints.

use super::points::Curve;
use super::{BUDGETS, MR_TARGETS};
use crate::eval::metrics::Row;

/// The tables `eomap frontier` prints: lowest MR at each aggressiveness
/// budget, lowest aggressiveness at each MR target, read on the validation
/// set, with UR0.5 at each point and the trivial map's UR beside.
pub fn format_tables(curves: &[Curve], trivial: &Row) -> String {
    // The method column fits the longest name (`oracle+rate`, `float+cm`).
    let w = curves.iter().map(|c| c.method.len()).max().unwrap_or(0).max(6);
    let budgets: Vec<String> = BUDGETS.iter().map(|b| format!("<= {b}")).collect();
    let mut s = String::from("lowest MR % (validation) at aggressiveness <= budget, operating point chosen on calibration; UR0.5 in brackets\n");
    s += &table(curves, w, &budgets, 16, |c| {
        c.at_aggressiveness
            .iter()
            .map(|p| p.map(|p| format!("{:.2} ({:.1}) {:.1}", p.val.mr, p.val.ur_05, p.val.aggressiveness)))
            .collect()
    });
    s += "(each cell: MR (UR0.5) aggressiveness, on validation)\n\n";
    s += "best case: lowest MR % within each budget on validation's own curve, two points mixed over cells (chosen on validation: for comparing methods, not an operating point)\n";
    s += &table(curves, w, &budgets, 11, |c| {
        c.best_case_at_aggressiveness
            .iter()
            .map(|p| p.map(|p| format!("{:.2} {:.1}", p.mr, p.aggressiveness)))
            .collect()
    });
    s += "(each cell: MR aggressiveness)\n\n";
    s += "lowest aggressiveness (validation) at MR <= target, operating point chosen on calibration; (MR, UR0.5)\n";
    let targets: Vec<String> = MR_TARGETS.iter().map(|t| format!("MR <= {t} %")).collect();
    s += &table(curves, w, &targets, 22, |c| {
        c.at_mr
            .iter()
            .map(|p| p.map(|p| format!("{:.2} (MR {:.2}, {:.1})", p.val.aggressiveness, p.val.mr, p.val.ur_05)))
            .collect()
    });
    s += &format!(
        "\ntrivial map (every decided cell one code below T) on validation: UR0.3 {:.1}, UR0.5 {:.1}, UR0.7 {:.1} %, MR {:.2} %, aggressiveness {:.2}\n",
        trivial.ur_03, trivial.ur_05, trivial.ur_07, trivial.mr, trivial.aggressiveness
    );
    s += "as shipped (validation):\n";
    for c in curves {
        let Some(shipped) = &c.shipped else { continue };
        let r = &shipped.val;
        s += &format!(
            "  {:<w$} {:<26} MR {:.2} %, aggressiveness {:.2}, UR0.5 {:.1}\n",
            c.method.to_uppercase(),
            shipped.knob.describe(),
            r.mr,
            r.aggressiveness,
            r.ur_05
        );
    }
    s
}

/// One table of [`format_tables`]: a row per curve (its name `name_width`
/// wide), a column per heading (`cell_width` wide), `-` where a curve has
/// no cell.
fn table(
    curves: &[Curve],
    name_width: usize,
    headings: &[String],
    cell_width: usize,
    cells: impl Fn(&Curve) -> Vec<Option<String>>,
) -> String {
    let mut s = format!("{:<name_width$}", "method");
    for h in headings {
        s += &format!(" {h:>cell_width$}");
    }
    s.push('\n');
    for c in curves {
        s += &format!("{:<name_width$}", c.method.to_uppercase());
        for cell in cells(c) {
            s += &format!(" {:>cell_width$}", cell.as_deref().unwrap_or("-"));
        }
        s.push('\n');
    }
    s
}
