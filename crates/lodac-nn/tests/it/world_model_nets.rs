//! Shapes and basic behaviour of the world-model networks (conv encoder/decoder, GRU, RSSM).

use lodac_nn::{
    Tensor, TensorData, WorldModelNetConfig, default_device, images_to_tensor, module_tensors,
    seed, tensor_to_images,
};

fn tiny() -> WorldModelNetConfig {
    WorldModelNetConfig {
        action: 2,
        stoch: 3,
        deter: 4,
        hidden: 5,
        heads: 2,
        depth: 2,
        min_std: 0.1,
        learned_reward_std: false,
    }
}

#[test]
fn shapes_of_every_part() {
    // flex's generator is process-wide: no other test may draw while this one does.
    let _rng = crate::common::rng_lock();
    let device = default_device();
    seed(&device, 0);
    let cfg = tiny();
    let wm = cfg.init(&device);
    let (b, t) = (2, 3);
    let images = vec![128u8; b * t * 64 * 64 * 3];
    let x = images_to_tensor(&images, b * t, 64, 64, &device);
    assert_eq!(x.dims(), [b * t, 3, 64, 64]);
    let embed = wm.encoder.forward(x);
    assert_eq!(embed.dims(), [b * t, 64]);
    assert_eq!(wm.encoder.embed_size(), 64);
    let embed = embed.reshape([b, t, 64]);
    let action = Tensor::<3>::zeros([b, t, 2], &device);
    let noise = Tensor::<3>::zeros([b, t, 3], &device);
    let mut is_first = vec![false; b * t];
    is_first[0] = true;
    is_first[t + 1] = true;
    let post = wm.rssm.observe(embed, action, &is_first, noise, None);
    assert_eq!(post.deter.dims(), [b, t, 4]);
    assert_eq!(post.stoch.dims(), [b, t, 3]);
    assert!(post.std.clone().min().into_scalar::<f32>() >= 0.1);
    let (pm, ps) = wm.rssm.prior_per_step(post.deter.clone(), &[0, 1, 0]);
    assert_eq!(pm.dims(), [b, t, 3]);
    assert_eq!(ps.dims(), [b, t, 3]);
    // The masked all-heads path equals running each head alone.
    let d2 = post.deter.clone().reshape([b * t, 4]);
    let (m_all, _) = wm.rssm.prior_all(d2.clone());
    assert_eq!(m_all.dims(), [2, b * t, 3]);
    let (m1, _) = wm.rssm.prior_one(d2, 1);
    let m_all1 = m_all.narrow(0, 1, 1).reshape([b, t, 3]);
    let m1 = m1.reshape([b, t, 3]);
    let diff = (pm.narrow(1, 1, 1) - m1.clone().narrow(1, 1, 1))
        .abs()
        .max()
        .into_scalar::<f32>();
    assert!(diff < 1e-6, "{diff}");
    let diff = (m_all1 - m1).abs().max().into_scalar::<f32>();
    assert!(diff < 1e-6, "{diff}");
    let feat = post.feature();
    assert_eq!(feat.dims(), [b, t, 7]);
    let img = wm.decoder.forward(feat.clone().reshape([b * t, 7]));
    assert_eq!(img.dims(), [b * t, 3, 64, 64]);
    assert_eq!(wm.reward_mean(feat).dims(), [b, t, 1]);
    let names: Vec<String> = module_tensors(&wm).into_keys().collect();
    for n in &names {
        eprintln!("{n}");
    }
    assert!(wm.num_params() > 0);
}

#[test]
fn image_conversion_round_trips() {
    let device = default_device();
    let images: Vec<u8> = (0..2 * 4 * 5 * 3).map(|i| (i * 7 % 256) as u8).collect();
    let x = images_to_tensor(&images, 2, 4, 5, &device);
    let host = x.into_data().try_to_vec::<f32>().expect("f32");
    assert!(host.iter().all(|v| (-0.5..=0.5).contains(v)));
    assert_eq!(tensor_to_images(&host, 2, 4, 5), images);
    let _ = TensorData::new(vec![0f32], [1]);
}
