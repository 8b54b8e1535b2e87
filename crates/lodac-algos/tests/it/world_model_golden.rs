//! The full ELBO of eq. 7 (and its gradient) of a tiny world model against PyTorch. Fixture:
//! `crates/lodac-nn/tests/golden/wm_golden.json` from `make_wm_golden.py` (float64 reference from
//! float32 weights, the same fixed batch, noise and prior heads).

use lodac_algos::world_model::{KlConfig, WmBatch, WmNoise, elbo};
use lodac_nn::{
    CheckpointReader, CheckpointWriter, GradientsParams, Tensor, TensorData, WorldModelNetConfig,
    default_device,
};
use serde_json::Value;

/// Relative tolerance of the loss terms (float32 sums over 12 288 pixels per frame).
const TOL_TERMS: f64 = 2e-5;
/// Relative tolerance of the gradient norm and of the gradient entries (relative to the largest entry
/// of that tensor's gradient).
const TOL_GRAD: f64 = 1e-3;

fn fixture() -> Value {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../lodac-nn/tests/golden/wm_golden.json"
    );
    serde_json::from_str(&std::fs::read_to_string(path).expect("read fixture")).expect("json")
}

fn floats(v: &Value) -> Vec<f32> {
    v.as_array()
        .expect("array")
        .iter()
        .map(|x| x.as_f64().expect("number") as f32)
        .collect()
}

fn u(v: &Value) -> usize {
    v.as_u64().expect("integer") as usize
}

fn pixels(n: usize) -> Vec<u8> {
    (0..n as u64)
        .map(|i| ((i.wrapping_mul(2_654_435_761) >> 13) & 255) as u8)
        .collect()
}

fn rel_close(got: f64, want: f64, tol: f64, what: &str) {
    assert!(
        (got - want).abs() <= tol * want.abs().max(1.0),
        "{what}: {got} vs torch {want}"
    );
}

#[test]
fn elbo_and_gradient_match_torch() {
    let f = fixture();
    let g = &f["elbo"];
    let c = &g["config"];
    let cfg = WorldModelNetConfig {
        action: u(&c["action"]),
        stoch: u(&c["stoch"]),
        deter: u(&c["deter"]),
        hidden: u(&c["hidden"]),
        heads: u(&c["heads"]),
        depth: u(&c["depth"]),
        min_std: c["min_std"].as_f64().expect("min_std"),
        learned_reward_std: false,
    };
    let device = default_device();
    // Load the torch weights through the checkpoint format (names and shapes checked by the loader).
    let mut w = CheckpointWriter::new(0, serde_json::json!({}));
    for (name, p) in g["params"].as_object().expect("params") {
        let shape: Vec<usize> = p["shape"]
            .as_array()
            .expect("shape")
            .iter()
            .map(u)
            .collect();
        let data = floats(&p["data"]);
        match shape.len() {
            1 => w.add_tensor(
                name,
                &Tensor::<1>::from_data(TensorData::new(data, shape), &device),
            ),
            2 => w.add_tensor(
                name,
                &Tensor::<2>::from_data(TensorData::new(data, shape), &device),
            ),
            3 => w.add_tensor(
                name,
                &Tensor::<3>::from_data(TensorData::new(data, shape), &device),
            ),
            4 => w.add_tensor(
                name,
                &Tensor::<4>::from_data(TensorData::new(data, shape), &device),
            ),
            r => panic!("rank {r}"),
        };
    }
    let bytes = w.to_bytes().expect("serialise");
    let reader = CheckpointReader::from_bytes("golden".into(), &bytes).expect("read back");
    let model = reader
        // Drawn inside `seeded` (then overwritten): flex's generator is process-wide, and a draw
        // outside its lock would disturb another test's seeded construction.
        .load_module("", lodac_nn::seeded(&device, 0, || cfg.init(&device)))
        .expect("load torch weights");
    assert_eq!(
        model.num_params(),
        u(&g["num_params"]),
        "parameter count vs torch"
    );

    let (b, t) = (u(&g["batch"]), u(&g["seq_len"]));
    let batch = WmBatch {
        batch: b,
        seq_len: t,
        height: 64,
        width: 64,
        action_dim: cfg.action,
        image: pixels(b * t * 64 * 64 * 3),
        action: floats(&g["action"]),
        reward: floats(&g["reward"]),
        is_first: g["is_first"]
            .as_array()
            .expect("is_first")
            .iter()
            .map(|v| v.as_bool().expect("bool"))
            .collect(),
    };
    batch.check().expect("batch");
    let noise = WmNoise {
        posterior: floats(&g["noise"]),
        heads: g["heads"]
            .as_array()
            .expect("heads")
            .iter()
            .map(u)
            .collect(),
    };
    for case in g["cases"].as_array().expect("cases") {
        let kl = KlConfig {
            scale: case["kl_scale"].as_f64().expect("scale"),
            free_nats: case["free_nats"].as_f64().expect("free"),
            balance: case["kl_balance"].as_f64(),
        };
        let what = format!("{kl:?}");
        let terms = elbo(&model, &batch, &noise, kl, &device);
        let get = |x: Tensor<1>| f64::from(x.into_scalar::<f32>());
        rel_close(
            get(terms.image_ll.clone()),
            case["image_ll"].as_f64().expect("v"),
            TOL_TERMS,
            &format!("image_ll {what}"),
        );
        rel_close(
            get(terms.reward_ll.clone()),
            case["reward_ll"].as_f64().expect("v"),
            TOL_TERMS,
            &format!("reward_ll {what}"),
        );
        rel_close(
            get(terms.kl.clone()),
            case["kl"].as_f64().expect("v"),
            TOL_TERMS,
            &format!("kl {what}"),
        );
        rel_close(
            get(terms.loss.clone()),
            case["loss"].as_f64().expect("v"),
            TOL_TERMS,
            &format!("loss {what}"),
        );
        let grads = GradientsParams::from_grads(terms.loss.backward(), &model);
        let norm = f64::from(lodac_nn::global_grad_norm(&model, &grads).to_f32());
        rel_close(
            norm,
            case["grad_norm"].as_f64().expect("v"),
            TOL_GRAD,
            &format!("grad norm {what}"),
        );
        let check = |name: &str, got: Vec<f32>| {
            let want = floats(&case["grads"][name]);
            assert_eq!(got.len(), want.len(), "{name}");
            let scale = want.iter().fold(0f32, |m, v| m.max(v.abs())).max(1e-6);
            for (i, (a, b)) in got.iter().zip(&want).enumerate() {
                assert!(
                    f64::from((a - b).abs()) <= TOL_GRAD * f64::from(scale),
                    "grad {name}[{i}] {what}: {a} vs torch {b} (max |g| {scale})"
                );
            }
        };
        let host2 = |id| {
            grads
                .get::<2>(id)
                .expect("grad")
                .into_data()
                .try_into_vec::<f32>()
                .expect("f32")
        };
        let host3 = |id| {
            grads
                .get::<3>(id)
                .expect("grad")
                .into_data()
                .try_into_vec::<f32>()
                .expect("f32")
        };
        let host4 = |id| {
            grads
                .get::<4>(id)
                .expect("grad")
                .into_data()
                .try_into_vec::<f32>()
                .expect("f32")
        };
        check(
            "rssm.gru.hidden.weight",
            host2(model.rssm.gru.hidden.weight.id),
        );
        check("rssm.prior.w1", host3(model.rssm.prior.w1.id));
        check(
            "encoder.convs.0.weight",
            host4(model.encoder.convs[0].weight.id),
        );
        check(
            "decoder.deconvs.3.weight",
            host4(model.decoder.deconvs[3].weight.id),
        );
    }
}
