//! `m7 campaign` end to end: two short truth-only games as child processes, the campaign's
//! summary, CSV and plot, kept logs, and errors for bad input.

use std::process::{Command, Output};

fn m7() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_m7"));
    c.current_dir(env!("CARGO_MANIFEST_DIR"))
        .env("M7_LOG", "warn");
    c
}

fn text(out: &Output) -> String {
    format!(
        "stdout: {}\nstderr: {}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    )
}

#[test]
fn two_games_make_a_summary_a_csv_and_a_plot() {
    let dir = tempfile::tempdir().unwrap();
    let summary = dir.path().join("out/campaign.json");
    let csv = dir.path().join("out/campaign.csv");
    let plot = dir.path().join("out/campaign.png");
    let keep = dir.path().join("logs");
    let out = m7()
        .args([
            "campaign",
            "--seeds",
            "1-2",
            "--jobs",
            "2",
            "--duration",
            "5",
        ])
        .arg("--summary-json")
        .arg(&summary)
        .arg("--csv")
        .arg(&csv)
        .arg("--plot")
        .arg(&plot)
        .arg("--keep-logs")
        .arg(&keep)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", text(&out));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("targets over green:"), "{}", text(&out));
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&summary).unwrap()).unwrap();
    for key in [
        "games",
        "seeds",
        "perfect_info",
        "mean_targets_over_green",
        "ci95_targets_over_green",
        "sd_targets_over_green",
        "mean_targets_lost",
        "mean_top_touches",
        "mean_blocks",
        "total_violations",
        "crashes",
        "runs_ended_early",
        "min_obstacle_clearance_m",
        "failed_seeds",
        "wall_seconds",
        "herding_curve",
        "per_game",
    ] {
        assert!(
            v.get(key).is_some(),
            "the campaign summary lacks {key}: {v}"
        );
    }
    assert_eq!(v["games"], 2, "{v}");
    assert_eq!(v["seeds"], serde_json::json!([1, 2]));
    assert_eq!(v["failed_seeds"], serde_json::json!([]));
    assert_eq!(v["perfect_info"], false);
    assert!(v["ci95_targets_over_green"].is_number(), "{v}");
    let games = v["per_game"].as_array().unwrap();
    assert_eq!(games.len(), 2);
    for (g, seed) in games.iter().zip([1, 2]) {
        assert_eq!(g["seed"], seed);
        assert!(
            (g["sim_seconds"].as_f64().unwrap() - 5.0).abs() < 0.1,
            "{g}"
        );
        assert_eq!(g["drone_crashed"], false, "{g}");
    }
    assert_eq!(v["runs_ended_early"], 0, "{v}");
    let csv = std::fs::read_to_string(&csv).unwrap();
    assert_eq!(csv.lines().count(), 3, "{csv}");
    assert!(csv.starts_with("seed,targets_over_green,"));
    let png = std::fs::read(&plot).unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    for seed in [1, 2] {
        for ext in ["json", "log", "mcap"] {
            let p = keep.join(format!("seed{seed}.{ext}"));
            assert!(p.is_file(), "{} was not kept", p.display());
        }
    }
}

#[test]
fn bad_input_is_an_error_not_a_panic() {
    let dir = tempfile::tempdir().unwrap();
    let summary = dir.path().join("c.json");
    let s = summary.to_str().unwrap();
    let unwritable = dir.path().join("c.json/inside.json");
    std::fs::write(&summary, "{}").unwrap();
    for (args, says) in [
        (vec!["--seeds", "5-2", "--summary-json", s], "backwards"),
        (vec!["--seeds", "x", "--summary-json", s], "not a seed"),
        (vec!["--seeds", "1,1", "--summary-json", s], "twice"),
        (
            vec!["--seeds", "1", "--jobs", "0", "--summary-json", s],
            "--jobs",
        ),
        (
            vec!["--seeds", "1", "--duration", "0", "--summary-json", s],
            "--duration",
        ),
        (
            vec!["--seeds", "1", "--set", "arena.seed=4", "--summary-json", s],
            "--seeds",
        ),
        (
            vec![
                "--seeds",
                "1",
                "--summary-json",
                unwritable.to_str().unwrap(),
            ],
            "--summary-json",
        ),
        (
            vec![
                "--seeds",
                "1",
                "--summary-json",
                s,
                "--config-dir",
                "/nonexistent-m7",
            ],
            "config",
        ),
    ] {
        let out = m7().arg("campaign").args(&args).output().unwrap();
        let all = text(&out);
        assert!(!out.status.success(), "{args:?} succeeded: {all}");
        assert!(all.contains(says), "{args:?}: no `{says}` in {all}");
        assert!(!all.contains("panicked"), "{args:?}: {all}");
    }
    assert_eq!(std::fs::read_to_string(&summary).unwrap(), "{}");
}
