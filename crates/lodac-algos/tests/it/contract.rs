//! The agent contract, one test for all five latent agents (LODAC, LODAC-neutral, LOMPO, COMBO,
//! LODAC-O), each built through the shared [`Learner`]: the same seed gives the same metrics and
//! actions (another seed does not), a run saved and restored into a fresh agent continues exactly as
//! the uninterrupted one, and a checkpoint the agent cannot take (another algorithm's, one without
//! its state blob, its own algorithm's with other network sizes, or one without optimizer state) is
//! refused with an error that names the reason, leaving the agent as it was. And every algorithm,
//! SAC included, logs its updates under the names of docs/metrics.md's table, and only those.

use std::collections::BTreeSet;

use crate::common::{self, FEAT, check_resume_equals_uninterrupted, check_same_seed_same_metrics};
// The small settings of each algorithm's own tests.
use crate::combo::small as combo;
use crate::lodac_o::small_config as lodac_o;
use crate::lompo::small as lompo;

use lodac_algos::agent::AgentState;
use lodac_algos::lodac::LodacConfig;
use lodac_algos::sac::UpdateMetrics;
use lodac_algos::{
    Algorithm, Combo, ComboConfig, LatentAgent, Learner, Lodac, LodacO, LodacOConfig, Lompo,
    LompoConfig,
};
use lodac_core::SeedTree;
use lodac_core::risk::RiskMeasure;
use lodac_nn::{CheckpointReader, CheckpointWriter, default_device};

/// Feature and action dimensions of `common::fixed_buffers`.
const DIMS: (usize, usize) = (3, 1);

fn lodac() -> LodacConfig {
    LodacConfig {
        critic_hidden: 16,
        embedding: 8,
        num_quantiles: 8,
        num_target_quantiles: 8,
        actor_hidden: vec![16],
        batch_real: 16,
        batch_synthetic: 16,
        ..LodacConfig::default()
    }
}

fn lodac_neutral() -> LodacConfig {
    LodacConfig {
        risk: RiskMeasure::Neutral,
        ..lodac()
    }
}

fn agent<A: Algorithm>(config: &A::Config, seed: u64) -> Learner<A> {
    let _g = common::rng_lock();
    Learner::<A>::new(
        config,
        DIMS.0,
        DIMS.1,
        &SeedTree::new(seed).child("contract"),
        &default_device(),
    )
    .expect("valid config")
}

/// The checkpoint bytes of `agent` after two updates.
fn checkpoint(agent: &mut dyn LatentAgent) -> Vec<u8> {
    let (real, synthetic) = common::fixed_buffers(3);
    common::train(
        agent,
        &real,
        &synthetic,
        2,
        &mut SeedTree::new(4).child("b").rng(),
    );
    let mut w = CheckpointWriter::new(agent.updates(), serde_json::json!({"algo": agent.algo()}));
    agent.add_to_checkpoint(&mut w);
    w.to_bytes().expect("serialise")
}

/// Loading `bytes` into `agent` fails with a message containing `why`, and the agent acts and counts
/// as before.
fn refused(agent: &mut dyn LatentAgent, bytes: &[u8], why: &str) {
    let before = (agent.updates(), agent.mean_action(&FEAT, 2));
    let r = CheckpointReader::from_bytes("other.safetensors".into(), bytes).expect("read back");
    let err = agent.load_from_checkpoint(&r).expect_err("refused");
    let message = err.to_string();
    assert!(
        message.contains(why),
        "{}: error `{message}` does not say `{why}`",
        agent.algo()
    );
    let after = (agent.updates(), agent.mean_action(&FEAT, 2));
    assert_eq!(
        before,
        after,
        "{}: a refused load changed the agent",
        agent.algo()
    );
}

/// The whole contract for algorithm `A` with `config`; `wider` is the same algorithm with other
/// network sizes, `other` another algorithm's agent.
fn contract<A: Algorithm + 'static>(
    config: A::Config,
    wider: A::Config,
    other: &mut dyn LatentAgent,
) {
    check_same_seed_same_metrics(|seed| agent::<A>(&config, seed), 11, &[]);
    check_resume_equals_uninterrupted(|| agent::<A>(&config, 5), 12, |_, _| {});

    let mut fresh = agent::<A>(&config, 6);
    refused(&mut fresh, &checkpoint(other), "was written by the");

    let mut w = CheckpointWriter::new(0, serde_json::json!({}));
    w.add_module("agent", &agent::<A>(&config, 7).nets);
    refused(&mut fresh, &w.to_bytes().expect("serialise"), "agent.state");

    let mut wide = agent::<A>(&wider, 8);
    refused(&mut fresh, &checkpoint(&mut wide), "agent.");

    // Networks and state of another seed but no optimizer state: the networks would load, so only an
    // all-or-nothing load leaves the agent as it was.
    let mut w = CheckpointWriter::new(0, serde_json::json!({}));
    w.add_module("agent", &agent::<A>(&config, 9).nets);
    let rng = SeedTree::new(9).rng();
    AgentState::new(A::NAME, 3, &[("update", &rng), ("act", &rng)]).write(&mut w);
    refused(
        &mut fresh,
        &w.to_bytes().expect("serialise"),
        "agent.optim.",
    );
}

#[test]
fn every_agent_is_deterministic_resumes_exactly_and_refuses_what_it_cannot_load() {
    let wide_lodac = LodacConfig {
        critic_hidden: 24,
        ..lodac()
    };
    let mut other = agent::<Lompo>(&lompo(), 1);
    contract::<Lodac>(lodac(), wide_lodac.clone(), &mut other);
    let wide_neutral = LodacConfig {
        risk: RiskMeasure::Neutral,
        ..wide_lodac
    };
    contract::<Lodac>(lodac_neutral(), wide_neutral, &mut other);

    let mut other = agent::<Combo>(&combo(), 1);
    let wide = LompoConfig {
        critic_hidden: vec![24],
        ..lompo()
    };
    contract::<Lompo>(lompo(), wide, &mut other);

    let mut other = agent::<LodacO>(&lodac_o(), 1);
    let wide = ComboConfig {
        critic_hidden: vec![24],
        ..combo()
    };
    contract::<Combo>(combo(), wide, &mut other);

    let mut other = agent::<Lodac>(&lodac(), 1);
    let wide = LodacOConfig {
        critic_hidden: 24,
        ..lodac_o()
    };
    contract::<LodacO>(lodac_o(), wide, &mut other);
}

/// The `train/` tags of docs/metrics.md's table, the one vocabulary of every algorithm's updates.
fn documented_train_tags() -> BTreeSet<String> {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../docs/metrics.md");
    let text = std::fs::read_to_string(path).expect("docs/metrics.md");
    text.lines()
        .filter_map(|l| l.strip_prefix("| `train/"))
        .map(|l| l.split('`').next().expect("a tag").to_string())
        .collect()
}

/// The names `agent` logs (`train/<name>`) over two updates (LODAC-O steps its actor on the second).
fn logged_names(agent: &mut dyn LatentAgent) -> BTreeSet<String> {
    let (real, synthetic) = common::fixed_buffers(13);
    common::train(
        agent,
        &real,
        &synthetic,
        2,
        &mut SeedTree::new(14).child("b").rng(),
    )
    .into_iter()
    .flatten()
    .map(|(name, _)| name.to_string())
    .collect()
}

#[test]
fn every_algorithm_logs_its_updates_in_the_documented_vocabulary() {
    let documented = documented_train_tags();
    let sac = UpdateMetrics {
        qf1_loss: 1.0,
        qf2_loss: 2.0,
        qf1_value: 3.0,
        qf2_value: 4.0,
        actor_loss: 0.0,
        alpha_loss: 0.0,
        alpha: 0.0,
        entropy: 0.0,
    };
    let logged: Vec<(&str, BTreeSet<String>)> = vec![
        ("lodac", logged_names(&mut agent::<Lodac>(&lodac(), 1))),
        (
            "lodac with bc_alpha",
            logged_names(&mut agent::<Lodac>(
                &LodacConfig {
                    bc_alpha: Some(2.5),
                    ..lodac()
                },
                1,
            )),
        ),
        ("lompo", logged_names(&mut agent::<Lompo>(&lompo(), 1))),
        ("combo", logged_names(&mut agent::<Combo>(&combo(), 1))),
        ("lodac-o", logged_names(&mut agent::<LodacO>(&lodac_o(), 1))),
        (
            "sac",
            sac.tagged().iter().map(|(n, _)| n.to_string()).collect(),
        ),
    ];
    let mut all = BTreeSet::new();
    for (algo, names) in &logged {
        for name in names {
            assert!(
                !name.contains('/') && *name == name.to_lowercase(),
                "{algo}: `{name}` is not a flat snake_case name"
            );
            assert!(
                documented.contains(name),
                "{algo} logs train/{name}, which docs/metrics.md does not list"
            );
        }
        all.extend(names.iter().cloned());
    }
    let stale: Vec<&String> = documented.difference(&all).collect();
    assert!(
        stale.is_empty(),
        "docs/metrics.md lists train/ tags nothing logs: {stale:?}"
    );
    // The twin critics' values are logged once, as their mean.
    let tagged: Vec<(&str, f32)> = sac.tagged().to_vec();
    assert!(tagged.contains(&("critic_loss", 1.5)) && tagged.contains(&("q_mean", 3.5)));
}
