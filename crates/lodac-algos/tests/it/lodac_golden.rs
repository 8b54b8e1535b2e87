//! LODAC's loss functions against numpy on fixed inputs. Fixture: `tests/golden/lodac_golden.json`
//! from `tests/golden/make_lodac_golden.py` (float64 references of CODAC's formulas on float32
//! inputs stored in the file).

use crate::common;

use common::{close, data, fixture, host, num, shape, t};
use lodac_algos::lodac::{
    Fractions, actor_objective, cql_gap, cql_penalty, lagrange_loss, quantile_huber_loss,
    random_partition, risk_weights, td_target,
};
use lodac_core::risk::RiskMeasure;
use lodac_nn::{Device, HostTensor, Tensor, TensorData, default_device};

#[test]
fn random_partition_matches_codac() {
    let f = fixture("lodac_golden.json");
    let g = &f["fractions"];
    let u: Vec<f64> = data(&g["u"]).iter().map(|&x| f64::from(x)).collect();
    let [rows, n] = [shape(&g["u"])[0], shape(&g["u"])[1]];
    let fr = random_partition(&u, rows, n);
    close("tau_hat", &fr.tau_hat, &data(&g["tau_hat"]), 1e-6);
    close("p", &fr.weights, &data(&g["p"]), 1e-6);
}

#[test]
fn quantile_huber_loss_matches_numpy_for_two_kappas() {
    let f = fixture("lodac_golden.json");
    let g = &f["huber"];
    let device = Device::flex();
    for case in g["cases"].as_array().expect("cases") {
        let kappa = num(&case["kappa"]);
        let loss = quantile_huber_loss(
            t(&g["pred"], &device),
            t(&g["target"], &device),
            t(&g["tau_hat"], &device),
            t(&g["target_weights"], &device),
            kappa,
        );
        close(
            &format!("huber kappa {kappa}"),
            &host(loss),
            &data(&case["loss"]),
            1e-5,
        );
    }
}

#[test]
fn cql_gap_penalty_and_lagrange_match_numpy() {
    let f = fixture("lodac_golden.json");
    let g = &f["cql"];
    let device = default_device();
    let gap = cql_gap(
        t(&g["q_cql"], &device),
        t(&g["log_density"], &device),
        t(&g["q_data"], &device),
    );
    close("gap", &host(gap.clone()), &data(&g["gap"]), 1e-5);
    // cql_push_up = "real": the push-up over the first rows only (the B_latent half of a batch).
    let rows = g["real_rows"].as_u64().expect("real_rows") as usize;
    let q_data = t::<3>(&g["q_data"], &device);
    let [k, _, n] = q_data.dims();
    let gap_real = cql_gap(
        t(&g["q_cql"], &device),
        t(&g["log_density"], &device),
        q_data.slice([0..k, 0..rows, 0..n]),
    );
    close(
        "gap (real rows)",
        &host(gap_real),
        &data(&g["gap_real"]),
        1e-5,
    );
    let (weight, threshold) = (num(&g["weight"]), num(&g["threshold"]));
    let alpha = Tensor::<1>::from_floats([num(&g["alpha_prime"]) as f32], &device);
    let penalty = cql_penalty(gap.clone(), alpha, weight, threshold);
    close("penalty", &host(penalty), &data(&g["penalty"]), 1e-5);
    let log_alpha =
        Tensor::<1>::from_floats([(num(&g["alpha_prime"]) as f32).ln()], &device).require_grad();
    let loss = lagrange_loss(
        log_alpha.clone(),
        gap,
        weight,
        threshold,
        num(&g["alpha_max"]),
    );
    close(
        "lagrange loss",
        &host(loss.clone()),
        &[num(&g["lagrange_loss"]) as f32],
        1e-5,
    );
    let grads = loss.backward();
    let grad = log_alpha.grad(&grads).expect("gradient of log alpha'");
    close(
        "lagrange grad",
        &HostTensor::from_tensor(grad).data,
        &[num(&g["lagrange_grad"]) as f32],
        1e-5,
    );
}

#[test]
fn td_target_matches_numpy() {
    let f = fixture("lodac_golden.json");
    let g = &f["td_target"];
    let device = Device::flex();
    let y = td_target(
        t(&g["rewards"], &device),
        t(&g["not_done"], &device),
        t(&g["next_q"], &device),
        t(&g["next_log_prob"], &device),
        Tensor::<1>::from_floats([num(&g["beta"]) as f32], &device),
        num(&g["gamma"]),
    );
    close("y", &host(y), &data(&g["y"]), 1e-5);
}

#[test]
fn actor_objective_matches_numpy_for_cvar_and_wang() {
    let f = fixture("lodac_golden.json");
    let g = &f["actor"];
    let device = Device::flex();
    let u: Vec<f64> = data(&g["u"]).iter().map(|&x| f64::from(x)).collect();
    let [rows, n] = [shape(&g["u"])[0], shape(&g["u"])[1]];
    let fr: Fractions = random_partition(&u, rows, n);
    for case in g["cases"].as_array().expect("cases") {
        let risk = match case["risk"].as_str().expect("risk") {
            "cvar" => RiskMeasure::Cvar { alpha: 0.7 },
            _ => RiskMeasure::Wang { eta: -0.75 },
        };
        let rw = risk_weights(&risk, None, &fr);
        close("risk weights", &rw, &data(&case["risk_weights"]), 1e-5);
        let (loss, rho) = actor_objective(
            t(&g["q"], &device),
            Tensor::from_data(TensorData::new(rw, [rows, n]), &device),
            t(&g["log_prob"], &device),
            Tensor::<1>::from_floats([num(&g["beta"]) as f32], &device),
        );
        close("rho", &host(rho), &data(&case["rho"]), 1e-5);
        close(
            "actor loss",
            &host(loss),
            &[num(&case["loss"]) as f32],
            1e-5,
        );
    }
}
