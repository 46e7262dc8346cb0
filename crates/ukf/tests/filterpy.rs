//! The UKF against filterpy's `UnscentedKalmanFilter` with `MerweScaledSigmaPoints` on a
//! nonlinear problem whose heading and bearing cross ±π: weights, sigma points, every prior
//! and posterior, the innovation covariance and the gain, to 1e-9.
//! Reference: `tests/data/filterpy_reference.json`, made by `tests/data/make_filterpy_reference.py`.

use nalgebra::{DMatrix, DVector};
use serde_json::Value;
use ukf::{MerweScaled, Ukf, UpdatePoints};

fn vec_of(v: &Value) -> DVector<f64> {
    DVector::from_vec(
        v.as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect(),
    )
}

fn mat_of(v: &Value) -> DMatrix<f64> {
    let rows: Vec<Vec<f64>> = v
        .as_array()
        .unwrap()
        .iter()
        .map(|r| {
            r.as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap())
                .collect()
        })
        .collect();
    DMatrix::from_fn(rows.len(), rows[0].len(), |i, j| rows[i][j])
}

static WORST: std::sync::Mutex<f64> = std::sync::Mutex::new(0.0);

fn close(what: &str, a: &DMatrix<f64>, b: &DMatrix<f64>) {
    assert_eq!(a.shape(), b.shape(), "{what}");
    let e = (a - b).amax();
    let mut w = WORST.lock().unwrap();
    *w = w.max(e);
    assert!(
        e < 1e-9,
        "{what}: max difference {e:e}\nours {a}\nfilterpy {b}"
    );
}

#[test]
fn matches_filterpy_to_1e_9() {
    let text = include_str!("data/filterpy_reference.json");
    let r: Value = serde_json::from_str(text).unwrap();
    let (alpha, beta, kappa) = (
        r["alpha"].as_f64().unwrap(),
        r["beta"].as_f64().unwrap(),
        r["kappa"].as_f64().unwrap(),
    );
    let dt = r["dt"].as_f64().unwrap();
    let beacon = vec_of(&r["beacon"]);
    let sp = MerweScaled::new(4, alpha, beta, kappa);
    let (wm, wc) = sp.weights();
    close(
        "Wm",
        &DMatrix::from_column_slice(9, 1, wm.as_slice()),
        &DMatrix::from_column_slice(9, 1, vec_of(&r["Wm"]).as_slice()),
    );
    close(
        "Wc",
        &DMatrix::from_column_slice(9, 1, wc.as_slice()),
        &DMatrix::from_column_slice(9, 1, vec_of(&r["Wc"]).as_slice()),
    );
    let mut f = Ukf::new(4, 2, sp);
    f.x = vec_of(&r["x0"]);
    f.p = mat_of(&r["P0"]);
    f.q = mat_of(&r["Q"]);
    f.r = mat_of(&r["R"]);
    f.state_angles = vec![2];
    f.measurement_angles = vec![1];
    // filterpy redraws the points from the prior after predict (`sigmas_f`), as Redraw does.
    f.update_points = UpdatePoints::Redraw;
    close(
        "sigma points",
        &f.points.points(&f.x, &f.p).unwrap(),
        &mat_of(&r["sigmas0"]),
    );
    let fx = |x: &DVector<f64>| {
        DVector::from_vec(vec![
            x[0] + x[3] * x[2].cos() * dt,
            x[1] + x[3] * x[2].sin() * dt,
            x[2] + 0.3 * dt,
            x[3],
        ])
    };
    let hx = |x: &DVector<f64>| {
        let (dx, dy) = (x[0] - beacon[0], x[1] - beacon[1]);
        DVector::from_vec(vec![dx.hypot(dy), dy.atan2(dx)])
    };
    let col = |v: &DVector<f64>| DMatrix::from_column_slice(v.len(), 1, v.as_slice());
    for (k, step) in r["steps"].as_array().unwrap().iter().enumerate() {
        f.predict(fx).unwrap();
        let prior_points = f.points.points(&f.x, &f.p).unwrap();
        close(
            &format!("step {k} prior sigma points"),
            &prior_points,
            &mat_of(&step["sigmas_f"]),
        );
        close(
            &format!("step {k} prior mean"),
            &col(&f.x),
            &col(&vec_of(&step["x_prior"])),
        );
        close(
            &format!("step {k} prior covariance"),
            &f.p,
            &mat_of(&step["P_prior"]),
        );
        f.update(&vec_of(&step["z"]), hx).unwrap();
        close(&format!("step {k} S"), &f.s, &mat_of(&step["S"]));
        close(&format!("step {k} K"), &f.k, &mat_of(&step["K"]));
        close(
            &format!("step {k} posterior mean"),
            &col(&f.x),
            &col(&vec_of(&step["x_post"])),
        );
        close(
            &format!(
                "step {k} posterior covariance (worst difference so far {:e})",
                *WORST.lock().unwrap()
            ),
            &f.p,
            &mat_of(&step["P_post"]),
        );
    }
    eprintln!(
        "largest difference from filterpy: {:e}",
        *WORST.lock().unwrap()
    );
}
