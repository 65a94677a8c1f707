//! A mutation fuzzer for everything eomap reads, on stable Rust.
//!
//! `cargo afl` and honggfuzz need their own toolchains and system libraries;
//! what matters here is narrower and fits a driver of our own: every input
//! kind has a [`Target`] with a seed corpus of real files, a mutator that
//! knows where the input's structure is, and a *fix-up* that repairs the
//! checksums (and sometimes the length field) after mutation, so that the
//! deep validation behind the framing is what gets exercised. Each execution
//! runs under `catch_unwind`; a panic is a crash, its input saved under
//! `fuzz/crashes/`, and every saved input under `fuzz/regressions/TARGET/`
//! is replayed by `cargo test` for good.
//!
//! Outcomes are counted by name (`Ok`, or the error variant the input met),
//! so a campaign shows how deep it went, not only that nothing broke.

// Hot ranges are lists of byte ranges; a list of one range is meant.
#![allow(clippy::single_range_in_vec_init)]

pub mod targets;

use std::collections::BTreeMap;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// What one execution found.
pub type Outcome = String;

/// One input kind.
pub trait Target: Sync {
    /// Name on the command line and in `fuzz/regressions/`.
    fn name(&self) -> &'static str;
    /// The seed corpus.
    fn seeds(&self) -> &[Vec<u8>];
    /// Byte ranges of a seed worth most of the mutations (headers, records,
    /// tables); the rest of the input still gets a share. Asked once per seed.
    fn hot(&self, input: &[u8]) -> Vec<std::ops::Range<usize>> {
        vec![0..input.len().min(64)]
    }
    /// Repairs what a reader checks first (checksums, length fields) so the
    /// mutation reaches the validation behind them; `rng` decides how much.
    fn fix_up(&self, input: &mut Vec<u8>, rng: &mut Rng);
    /// Runs the input through the code under test; never panics if the code
    /// under test does not.
    fn run(&self, input: &[u8]) -> Outcome;
}

/// xorshift64*: small, fast, deterministic per seed.
#[derive(Clone, Debug)]
pub struct Rng(u64);

impl Rng {
    /// A generator from a seed (any value).
    pub fn new(seed: u64) -> Self {
        Self(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1)
    }
    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
    /// Uniform in `0..n` (0 for `n == 0`).
    pub fn below(&mut self, n: usize) -> usize {
        if n == 0 {
            0
        } else {
            (self.next_u64() % n as u64) as usize
        }
    }
    /// True with probability `1 / n`.
    pub fn one_in(&mut self, n: usize) -> bool {
        self.below(n) == 0
    }
}

/// Values that sit on the edges readers get wrong.
const INTERESTING_32: [u32; 10] = [
    0,
    1,
    0xFFFF_FFFF,
    0x7FFF_FFFF,
    0x8000_0000,
    0x4000_0000,
    0x0000_FFFF,
    0x0000_0080,
    0x0000_007F,
    0x7F80_0000, // f32 infinity
];

/// One to four stacked mutations of `input`: bit flips, edge bytes, edge
/// words (aligned, as the formats' fields are), chunk copies, truncation and
/// extension. With `h` hot ranges a mutation lands in one of them with
/// probability `h / (h + h/3 + 1)` (1/2 for one range, about 3/4 for many),
/// anywhere in the input otherwise.
pub fn mutate(input: &mut Vec<u8>, hot: &[std::ops::Range<usize>], rng: &mut Rng) {
    for _ in 0..1 + rng.below(4) {
        if input.is_empty() {
            input.push(rng.next_u64() as u8);
            continue;
        }
        let at = match hot.get(rng.below(hot.len() + hot.len() / 3 + 1)) {
            Some(r) if !r.is_empty() && r.end <= input.len() => r.start + rng.below(r.len()),
            _ => rng.below(input.len()),
        };
        match rng.below(9) {
            0 | 1 => input[at] ^= 1 << rng.below(8),
            2 => input[at] = [0, 0xFF, 0x7F, 0x80, 1][rng.below(5)],
            3 => input[at] = rng.next_u64() as u8,
            4 | 5 => {
                let aligned = at & !3;
                if let Some(word) = input.get_mut(aligned..aligned + 4) {
                    let v = INTERESTING_32[rng.below(INTERESTING_32.len())];
                    let v = if rng.one_in(3) { v.wrapping_neg() } else { v };
                    word.copy_from_slice(&v.to_le_bytes());
                }
            }
            6 => {
                let from = rng.below(input.len());
                let len = (1 + rng.below(64)).min(input.len() - from).min(input.len() - at);
                let chunk = input[from..from + len].to_vec();
                input[at..at + len].copy_from_slice(&chunk);
            }
            7 => input.truncate(at),
            _ => {
                let extra = 1 + rng.below(16);
                let fill: Vec<u8> = (0..extra).map(|_| rng.next_u64() as u8).collect();
                input.splice(at..at, fill);
            }
        }
    }
}

/// What a campaign did.
#[derive(Debug, Default)]
pub struct Report {
    /// Executions run.
    pub executions: u64,
    /// Wall time, seconds.
    pub seconds: f64,
    /// Executions per outcome.
    pub outcomes: BTreeMap<Outcome, u64>,
    /// Inputs that panicked, as saved.
    pub crashes: Vec<PathBuf>,
}

impl Report {
    fn merge(&mut self, other: Report) {
        self.executions += other.executions;
        for (k, v) in other.outcomes {
            *self.outcomes.entry(k).or_default() += v;
        }
        self.crashes.extend(other.crashes);
    }
}

/// Runs `input` once, a panic caught and reported as `Err(message)`.
pub fn execute(target: &dyn Target, input: &[u8]) -> Result<Outcome, String> {
    catch_unwind(AssertUnwindSafe(|| target.run(input))).map_err(|panic| {
        panic
            .downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| panic.downcast_ref::<String>().cloned())
            .unwrap_or_else(|| "panic".into())
    })
}

/// `runs` executions of `target` on `threads` threads from `seed`: each a
/// seed input (in turn), mutated and fixed up. Crashing inputs are written
/// to `crashes` (created when the first one is found).
pub fn campaign(target: &dyn Target, runs: u64, seed: u64, threads: usize, crashes: &Path) -> Report {
    let start = Instant::now();
    let threads = threads.max(1) as u64;
    let quiet = std::panic::take_hook();
    std::panic::set_hook(Box::new(|_| {}));
    let mut report = std::thread::scope(|scope| {
        let workers: Vec<_> = (0..threads)
            .map(|t| {
                let share = runs / threads + u64::from(t < runs % threads);
                scope.spawn(move || {
                    worker(
                        target,
                        share,
                        seed ^ (t + 1).wrapping_mul(0xD1B5_4A32_D192_ED03),
                        crashes,
                    )
                })
            })
            .collect();
        let mut total = Report::default();
        for w in workers {
            total.merge(w.join().unwrap_or_default());
        }
        total
    });
    std::panic::set_hook(quiet);
    report.seconds = start.elapsed().as_secs_f64();
    report
}

fn worker(target: &dyn Target, runs: u64, seed: u64, crashes: &Path) -> Report {
    let mut rng = Rng::new(seed);
    let mut report = Report::default();
    let seeds = target.seeds();
    let hot: Vec<_> = seeds.iter().map(|s| target.hot(s)).collect();
    for i in 0..runs {
        let k = i as usize % seeds.len().max(1);
        let (Some(base), Some(hot)) = (seeds.get(k), hot.get(k)) else {
            break;
        };
        let mut input = base.clone();
        mutate(&mut input, hot, &mut rng);
        target.fix_up(&mut input, &mut rng);
        let outcome = match execute(target, &input) {
            Ok(outcome) => outcome,
            Err(message) => {
                let path = save_crash(crashes, target.name(), &input);
                report.crashes.extend(path);
                format!("CRASH: {message}")
            }
        };
        *report.outcomes.entry(outcome).or_default() += 1;
        report.executions += 1;
    }
    report
}

fn save_crash(dir: &Path, target: &str, input: &[u8]) -> Option<PathBuf> {
    let dir = dir.join(target);
    std::fs::create_dir_all(&dir).ok()?;
    let path = dir.join(format!("{:08x}.bin", eomap::crc::crc32(input.iter().copied())));
    std::fs::write(&path, input).ok()?;
    Some(path)
}

/// The name of an error's variant, for outcome counts: `BadLayer { layer: 3 }` → `BadLayer`.
pub fn variant<E: std::fmt::Debug>(e: &E) -> String {
    let s = format!("{e:?}");
    s.split(|c: char| !c.is_alphanumeric() && c != '_')
        .next()
        .unwrap_or("")
        .to_string()
}

/// Saved crash inputs of a target (`fuzz/regressions/TARGET/*`), for replay.
pub fn regressions(target: &str) -> Vec<(PathBuf, Vec<u8>)> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("regressions").join(target);
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .map(|d| d.filter_map(|e| e.ok().map(|e| e.path())).collect())
        .unwrap_or_default();
    files.sort();
    files
        .into_iter()
        .filter_map(|p| std::fs::read(&p).ok().map(|b| (p, b)))
        .collect()
}
