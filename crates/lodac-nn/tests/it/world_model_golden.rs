//! Golden tests of the world model's layers against PyTorch: `GruCell` vs `torch.nn.GRUCell`, one conv
//! layer (through the u8 NHWC -> f32 NCHW conversion) vs `torch.nn.Conv2d`, transposed convs vs
//! `torch.nn.ConvTranspose2d`. Fixtures: `tests/golden/wm_golden.json`, written by
//! `tests/golden/make_wm_golden.py` (float64 references from float32 weights).

use lodac_nn::burn::module::Param;
use lodac_nn::burn::nn::conv::{Conv2dConfig, ConvTranspose2dConfig};
use lodac_nn::{GruCellConfig, Tensor, TensorData, default_device, images_to_tensor};
use serde_json::Value;

/// Max abs error allowed, relative to max(1, |reference|): float32 arithmetic over sums of at most a
/// few hundred terms.
const TOL: f32 = 1e-5;

fn fixture() -> Value {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/golden/wm_golden.json");
    let text = std::fs::read_to_string(path).expect("read wm_golden.json");
    serde_json::from_str(&text).expect("parse wm_golden.json")
}

fn floats(v: &Value) -> Vec<f32> {
    v.as_array()
        .expect("array")
        .iter()
        .map(|x| x.as_f64().expect("number") as f32)
        .collect()
}

fn dims<const D: usize>(v: &Value) -> [usize; D] {
    let a: Vec<usize> = v
        .as_array()
        .expect("shape")
        .iter()
        .map(|x| x.as_u64().expect("dim") as usize)
        .collect();
    a.try_into().expect("rank")
}

fn usize_of(v: &Value) -> usize {
    v.as_u64().expect("integer") as usize
}

fn tensor<const D: usize>(data: Vec<f32>, shape: [usize; D]) -> Tensor<D> {
    Tensor::from_data(TensorData::new(data, shape), &default_device())
}

fn assert_close(got: Tensor<2>, want: &[f32], what: &str) {
    let got = got.into_data().try_into_vec::<f32>().expect("f32");
    assert_eq!(got.len(), want.len(), "{what}: length");
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        let tol = TOL * w.abs().max(1.0);
        assert!((g - w).abs() <= tol, "{what}[{i}]: {g} vs torch {w}");
    }
}

/// `pixel(i) = ((i * 2654435761) >> 13) & 255`, the fixture's image generator.
fn pixels(n: usize) -> Vec<u8> {
    (0..n as u64)
        .map(|i| ((i.wrapping_mul(2_654_435_761) >> 13) & 255) as u8)
        .collect()
}

#[test]
fn gru_cell_matches_torch() {
    // flex's generator is process-wide: no other test may draw while this one does.
    let _rng = crate::common::rng_lock();
    let f = fixture();
    let g = &f["gru"];
    let (i, h, b) = (
        usize_of(&g["input"]),
        usize_of(&g["hidden"]),
        usize_of(&g["batch"]),
    );
    let device = default_device();
    let mut cell = GruCellConfig::new(i, h).init(&device);
    // PyTorch stores [3H, in]; burn's Linear is [in, 3H].
    cell.input.weight = Param::from_tensor(tensor(floats(&g["weight_ih"]), [3 * h, i]).transpose());
    cell.hidden.weight =
        Param::from_tensor(tensor(floats(&g["weight_hh"]), [3 * h, h]).transpose());
    cell.input.bias = Some(Param::from_tensor(tensor(floats(&g["bias_ih"]), [3 * h])));
    cell.hidden.bias = Some(Param::from_tensor(tensor(floats(&g["bias_hh"]), [3 * h])));
    let x = tensor(floats(&g["x"]), [b, i]);
    let h0 = tensor(floats(&g["h"]), [b, h]);
    assert_close(cell.forward(x, h0), &floats(&g["out"]), "gru");
}

#[test]
fn conv_on_nhwc_images_matches_torch() {
    // flex's generator is process-wide: no other test may draw while this one does.
    let _rng = crate::common::rng_lock();
    let f = fixture();
    let c = &f["conv"];
    let (n, hh, ww) = (
        usize_of(&c["n"]),
        usize_of(&c["height"]),
        usize_of(&c["width"]),
    );
    let (cin, cout, k) = (
        usize_of(&c["in"]),
        usize_of(&c["out"]),
        usize_of(&c["kernel"]),
    );
    let device = default_device();
    let mut conv = Conv2dConfig::new([cin, cout], [k, k])
        .with_stride([2, 2])
        .init(&device);
    // burn's Conv2d weight layout is PyTorch's: [out, in, k, k].
    conv.weight = Param::from_tensor(tensor(floats(&c["weight"]), [cout, cin, k, k]));
    conv.bias = Some(Param::from_tensor(tensor(floats(&c["bias"]), [cout])));
    let x = images_to_tensor(&pixels(n * hh * ww * 3), n, hh, ww, &device);
    let y = conv.forward(x);
    let shape: [usize; 4] = dims(&c["y_shape"]);
    assert_eq!(y.dims(), shape);
    assert_close(y.flatten(1, 3), &floats(&c["y"]), "conv");
}

#[test]
fn transposed_convs_match_torch() {
    // flex's generator is process-wide: no other test may draw while this one does.
    let _rng = crate::common::rng_lock();
    let f = fixture();
    for (j, c) in f["deconv"].as_array().expect("deconv").iter().enumerate() {
        let (cin, cout, k) = (
            usize_of(&c["in"]),
            usize_of(&c["out"]),
            usize_of(&c["kernel"]),
        );
        let device = default_device();
        let mut dc = ConvTranspose2dConfig::new([cin, cout], [k, k])
            .with_stride([2, 2])
            .init(&device);
        // burn's ConvTranspose2d weight layout is PyTorch's: [in, out, k, k].
        dc.weight = Param::from_tensor(tensor(floats(&c["weight"]), [cin, cout, k, k]));
        dc.bias = Some(Param::from_tensor(tensor(floats(&c["bias"]), [cout])));
        let x = tensor(floats(&c["x"]), dims::<4>(&c["x_shape"]));
        let y = dc.forward(x);
        assert_eq!(y.dims(), dims::<4>(&c["y_shape"]), "deconv {j}");
        assert_close(y.flatten(1, 3), &floats(&c["y"]), &format!("deconv {j}"));
    }
}
