//! App. B relabelling: r_bar calibration (ties included) and the penalty's frequency, placement and
//! reproducibility.
#![allow(clippy::needless_range_loop)] // indices are the row numbers the assertions talk about

use crate::common;

use lodac_core::SeedTree;
use lodac_data::{
    Episode, StochasticReward, calibrate_r_bar, clean_rewards, fraction_above, relabel,
};

#[test]
fn calibration_of_distinct_rewards_is_the_median() {
    let rewards: Vec<f32> = (0..1000)
        .map(|i| ((i * 7919) % 1000) as f32 / 10.0)
        .collect();
    let cal = calibrate_r_bar(&rewards).expect("calibrate");
    assert_eq!(cal.fraction_above, 0.5);
    assert!(cal.r_bar > 49.9 && cal.r_bar < 50.0, "{}", cal.r_bar);
    // Odd count: 1/3 and 2/3 above are equally close to 1/2; the lower threshold (2/3 above) wins.
    let cal = calibrate_r_bar(&[3.0, 1.0, 2.0]).expect("calibrate");
    assert!((cal.fraction_above - 2.0 / 3.0).abs() < 1e-12, "{cal:?}");
    assert_eq!(cal.r_bar, 1.5);
    assert_eq!(
        fraction_above(&[3.0, 1.0, 2.0], cal.r_bar),
        cal.fraction_above
    );
}

#[test]
fn calibration_handles_ties() {
    // 70% of the transitions sit at the maximum reward (a saturated DMC reward), 30% below, all distinct.
    // The plain median is 1.0 and leaves nothing above it; the best achievable split is 0.7 above.
    let mut rewards: Vec<f32> = (0..300).map(|i| i as f32 / 1000.0).collect();
    rewards.extend(std::iter::repeat_n(1.0, 700));
    let cal = calibrate_r_bar(&rewards).expect("calibrate");
    assert!((cal.fraction_above - 0.7).abs() < 1e-12, "{cal:?}");
    assert!(cal.r_bar > 0.299 && cal.r_bar < 1.0, "{cal:?}");

    // Ties in the middle: 40% at 0, 20% at 0.5, 40% at 1. Thresholds give 0.6 or 0.4 above (equally far
    // from 0.5); the lower threshold wins, and the fraction achieved is what is reported.
    let mut rewards = vec![0.0f32; 400];
    rewards.extend(vec![0.5; 200]);
    rewards.extend(vec![1.0; 400]);
    let cal = calibrate_r_bar(&rewards).expect("calibrate");
    assert!((cal.fraction_above - 0.6).abs() < 1e-12, "{cal:?}");
    assert!(cal.r_bar > 0.0 && cal.r_bar < 0.5, "{cal:?}");

    // All equal: nothing can be above.
    let cal = calibrate_r_bar(&[2.0; 10]).expect("calibrate");
    assert_eq!(cal.fraction_above, 0.0);

    // Adjacent floats: the threshold still separates them.
    let a = 1.0f32;
    let b = f32::from_bits(a.to_bits() + 1);
    let cal = calibrate_r_bar(&[a, b]).expect("calibrate");
    assert_eq!(cal.fraction_above, 0.5, "{cal:?}");

    assert!(calibrate_r_bar(&[]).is_err());
    assert!(calibrate_r_bar(&[1.0, f32::NAN]).is_err());
}

/// 40 episodes of 501 rows with clean rewards in {0, 0.1, ..., 0.9}.
fn dataset() -> Vec<Episode> {
    (0..40)
        .map(|e| common::episode(e, 501, 2, 1, 0, false, false))
        .collect()
}

#[test]
fn penalties_hit_about_p0_above_r_bar_only() {
    let mut episodes = dataset();
    let clean_before = clean_rewards(&episodes);
    let cal = calibrate_r_bar(&clean_before).expect("calibrate");
    assert!((cal.fraction_above - 0.5).abs() < 0.01, "{cal:?}");
    let params = StochasticReward::paper(cal.r_bar);
    let mut rng = SeedTree::new(7).child("dataset").child("penalty").rng();
    let stats = relabel(&mut episodes, &params, &mut rng).expect("relabel");
    assert_eq!(stats.transitions, 40 * 500);
    assert_eq!(stats.fraction_above, cal.fraction_above);

    // Binomial(n_above, p0): 5 standard deviations.
    let n = stats.above as f64;
    let sd = (n * 0.1 * 0.9).sqrt();
    assert!(
        (stats.penalised as f64 - 0.1 * n).abs() < 5.0 * sd,
        "{} penalised of {} above",
        stats.penalised,
        stats.above
    );
    let mut penalised = 0;
    for (e, ep) in episodes.iter().enumerate() {
        let clean = ep.reward_clean.as_ref().expect("clean recorded");
        assert_eq!(ep.reward[0], 0.0, "placeholder untouched");
        assert_eq!(clean[0], 0.0);
        for t in 1..ep.len() {
            assert_eq!(clean[t], common::reward_value(e, t), "clean reward kept");
            if ep.reward[t] != clean[t] {
                assert!(clean[t] > cal.r_bar, "penalised at or below r_bar");
                assert_eq!(ep.reward[t], clean[t] - 8.0, "penalty is lambda");
                penalised += 1;
            }
        }
    }
    assert_eq!(penalised, stats.penalised);
    // clean_rewards reads reward_clean after relabelling: calibration input is unchanged.
    assert_eq!(clean_rewards(&episodes), clean_before);
}

#[test]
fn same_seed_same_penalties_and_relabelling_is_idempotent() {
    let run = |master: u64| {
        let mut episodes = dataset();
        let cal = calibrate_r_bar(&clean_rewards(&episodes)).expect("calibrate");
        let mut rng = SeedTree::new(master).child("penalty").rng();
        relabel(&mut episodes, &StochasticReward::paper(cal.r_bar), &mut rng).expect("relabel");
        episodes
    };
    let a = run(1);
    assert_eq!(a, run(1), "same seed, same data");
    assert_ne!(a, run(2), "another seed, other penalties");

    // Relabelling relabelled data with the same seed starts from the clean reward: same result.
    let mut again = a.clone();
    let cal = calibrate_r_bar(&clean_rewards(&again)).expect("calibrate");
    let mut rng = SeedTree::new(1).child("penalty").rng();
    relabel(&mut again, &StochasticReward::paper(cal.r_bar), &mut rng).expect("relabel");
    assert_eq!(again, a);
}

#[test]
fn draws_do_not_depend_on_other_rewards() {
    // Changing one transition's clean reward must not move the penalties of the others: one draw is
    // consumed per transition whatever its reward.
    let params = StochasticReward {
        p0: 0.5,
        ..StochasticReward::paper(0.45)
    };
    let mut a = dataset();
    let mut b = dataset();
    b[0].reward_clean.as_mut().expect("clean recorded")[3] = -1.0;
    b[0].reward[3] = -1.0;
    relabel(&mut a, &params, &mut SeedTree::new(5).rng()).expect("relabel");
    relabel(&mut b, &params, &mut SeedTree::new(5).rng()).expect("relabel");
    assert_eq!(a[1..], b[1..]);
    for t in (1..501).filter(|&t| t != 3) {
        assert_eq!(a[0].reward[t], b[0].reward[t], "row {t}");
    }
    assert!(
        relabel(
            &mut a,
            &StochasticReward { p0: 1.5, ..params },
            &mut SeedTree::new(5).rng()
        )
        .is_err()
    );
}
