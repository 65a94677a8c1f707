//! The metrics table in the paper's layout.

use crate::eval::metrics::Row;

/// The table in the paper's layout.
pub fn format_table(names: &[&str], rows: &[Row]) -> String {
    let mut s = format!(
        "{:<8} {:>7} {:>9} {:>10} {:>7} {:>7} {:>7} {:>8} {:>9}\n",
        "method", "MR %", "MR drv %", "MR unseen", "Aggr", "UR0.3", "UR0.5", "UR0.7", "MSE"
    );
    for (n, r) in names.iter().zip(rows) {
        s += &format!(
            "{:<8} {:>7.2} {:>9.2} {:>10.2} {:>7.2} {:>7.1} {:>7.1} {:>8.1} {:>9.2}\n",
            n.to_uppercase(),
            r.mr,
            r.mr_drivable,
            r.mr_unseen,
            r.aggressiveness,
            r.ur_03,
            r.ur_05,
            r.ur_07,
            r.mse
        );
    }
    s
}
