//! The `ci` rule's default `v_in` is what its calibration gives on the
//! calibration set (`eomap simulate --scenes 12 --seed 2`).

mod common;

#[test]
fn the_default_v_in_is_the_calibration_sets() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("tune");
    common::simulate(&data, 2, 12);
    let tune = eomap_tools::data::shard::read_dir(&data).unwrap();
    let calibrated = eomap_tools::eval::inflow::calibrate_v_in(&tune).expect("moving vehicles");
    assert_eq!(calibrated, eomap_tools::eval::inflow::DEFAULT_V_IN);
}
