//! `assets/vehicle.toml` is exactly `VehicleParams::default_m7()`, and the `[autopilot]`
//! estimator keys parse, override and reject as the rest of the file.

use arena_sim::estimator::EstimatorKind;
use arena_sim::params::VehicleParams;

fn shipped() -> toml::Table {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../assets/vehicle.toml");
    let mut t: toml::Table = toml::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    // The camera mounts are typed by the camera crate.
    t.remove("cameras");
    t
}

fn parse(t: &toml::Table) -> Result<VehicleParams, String> {
    toml::from_str(&toml::to_string(t).unwrap()).map_err(|e| e.to_string())
}

#[test]
fn the_shipped_file_is_default_m7_with_the_truth_estimator() {
    let v = parse(&shipped()).unwrap();
    assert_eq!(v, VehicleParams::default_m7());
    assert_eq!(v.autopilot.estimator, EstimatorKind::Truth);
}

#[test]
fn estimator_ekf2_parses_and_unknown_or_bad_ekf2_keys_are_named() {
    let mut t = shipped();
    let ap = t["autopilot"].as_table().unwrap().clone();
    let mut ap2 = ap.clone();
    ap2.insert("estimator".into(), "ekf2".into());
    t.insert("autopilot".into(), ap2.into());
    assert_eq!(parse(&t).unwrap().autopilot.estimator, EstimatorKind::Ekf2);

    let mut ap3 = ap.clone();
    ap3.insert("estimator".into(), "ekf3".into());
    t.insert("autopilot".into(), ap3.into());
    let e = parse(&t).unwrap_err();
    assert!(e.contains("truth") && e.contains("ekf2"), "{e}");

    let mut ap4 = ap.clone();
    let mut ekf = ap["ekf2"].as_table().unwrap().clone();
    ekf.insert("ev_gait".into(), 5.0.into());
    ap4.insert("ekf2".into(), ekf.into());
    t.insert("autopilot".into(), ap4.into());
    let e = parse(&t).unwrap_err();
    assert!(e.contains("ev_gait"), "{e}");

    let mut v = VehicleParams::default_m7();
    v.autopilot.ekf2.noaid_timeout = 0.0;
    let e = v.check(200.0);
    assert_eq!(e.len(), 1);
    assert_eq!(e[0].key, "autopilot.ekf2.noaid_timeout");
    assert_eq!(e[0].unit, "s");
}
