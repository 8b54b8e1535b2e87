//! Reading a SAC behaviour run directory (the files [`train()`](super::train()) writes): its policy index
//! (`checkpoints/policies.json`), which checkpoint is the expert and which the medium policy (paper
//! App. B), and its recorded training episodes (`episodes/train-*.json`), which `expert_replay` datasets
//! re-render ([`crate::datasets`]).

use std::path::{Path, PathBuf};

use anyhow::{Context, ensure};
use lodac_data::{BehaviourSource, RecordedEpisode};
use sha2::{Digest, Sha256};

use super::{EpisodeFile, PolicyIndex, PolicyIndexEntry};

/// The format string of the SAC run's episode files ([`EpisodeFile::format`]).
const EPISODE_FORMAT: &str = "lodac-sac-episode-v1";

/// Which recorded training episodes `expert_replay` takes ([`select_replay`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
pub enum ReplayPart {
    /// Episodes evenly spread over the whole run, first to last: what a uniform sample of a replay
    /// buffer holding the whole run contains (the default).
    #[default]
    Spread,
    /// The first episodes of the run (warm-up and early learning).
    First,
    /// The last episodes of the run: a replay buffer of `transitions` capacity at the end of training.
    Last,
}

impl ReplayPart {
    /// The name the manifest records (`behaviour.replay_part`).
    pub fn name(self) -> &'static str {
        match self {
            ReplayPart::Spread => "spread",
            ReplayPart::First => "first",
            ReplayPart::Last => "last",
        }
    }
}

/// A SAC behaviour run directory, checked: `checkpoints/policies.json` exists, parses and has at
/// least one entry.
#[derive(Clone, Debug)]
pub struct SacRun {
    /// The run directory.
    pub dir: PathBuf,
    /// Its policy index.
    pub index: PolicyIndex,
}

impl SacRun {
    /// Open `dir`, with errors naming what is missing.
    pub fn open(dir: &Path) -> anyhow::Result<Self> {
        ensure!(
            dir.is_dir(),
            "SAC run directory {} does not exist (make one with `lodac behaviour train --run-dir ...`)",
            dir.display()
        );
        let path = dir.join("checkpoints").join("policies.json");
        ensure!(
            path.is_file(),
            "{} has no checkpoints/policies.json: not a `lodac behaviour train` run, or it has not \
             reached its first evaluation yet",
            dir.display()
        );
        let text = std::fs::read_to_string(&path)
            .with_context(|| format!("reading {}", path.display()))?;
        let index: PolicyIndex =
            serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
        ensure!(
            !index.policies.is_empty(),
            "{} lists no policy checkpoint",
            path.display()
        );
        Ok(Self {
            dir: dir.to_path_buf(),
            index,
        })
    }

    /// The file of a policy checkpoint.
    pub fn policy_path(&self, entry: &PolicyIndexEntry) -> PathBuf {
        self.dir.join("checkpoints").join(&entry.file)
    }
}

/// The expert: the run's final policy, the last entry of `policies.json`.
pub fn select_expert(index: &PolicyIndex) -> anyhow::Result<&PolicyIndexEntry> {
    index
        .policies
        .last()
        .context("the policy index lists no checkpoint: there is no expert")
}

/// The medium policy (paper App. B): among the checkpoints saved before the final one, the one whose
/// mean evaluation return is closest to half the final (expert) policy's. The expert itself is not a
/// candidate, so an index needs at least two entries. On a tie the earlier checkpoint wins (fixed
/// order, so the choice is reproducible).
pub fn select_medium(index: &PolicyIndex) -> anyhow::Result<&PolicyIndexEntry> {
    let expert = select_expert(index)?;
    let earlier = &index.policies[..index.policies.len() - 1];
    ensure!(
        !earlier.is_empty(),
        "the policy index has only the final checkpoint (step {}): a medium policy needs an earlier \
         evaluated checkpoint (train with a smaller `sac.eval_every`)",
        expert.step
    );
    let target = 0.5 * expert.eval_return_mean;
    let mut best = &earlier[0];
    for entry in &earlier[1..] {
        if (entry.eval_return_mean - target).abs() < (best.eval_return_mean - target).abs() {
            best = entry;
        }
    }
    Ok(best)
}

/// Which recorded episodes (indices into `lens`, the transitions of each in run order) make up an
/// `expert_replay` dataset of `transitions` transitions: the fewest episodes of `part` whose total
/// reaches `transitions`, in run order (the caller cuts the last one to the exact count). Errors when
/// the run holds fewer transitions than asked: a smaller dataset would silently break comparisons
/// between datasets.
///
/// [`ReplayPart::Spread`] takes `k` episodes at the midpoints of `k` equal slices of the run,
/// `floor((2i + 1) n / 2k)`, with the smallest `k` that reaches the count.
pub fn select_replay(
    lens: &[usize],
    transitions: usize,
    part: ReplayPart,
) -> anyhow::Result<Vec<usize>> {
    ensure!(transitions > 0, "a dataset needs at least one transition");
    let available: usize = lens.iter().sum();
    ensure!(
        available >= transitions,
        "the run recorded {available} transitions in {} training episodes, fewer than the {transitions} \
         asked for (ask for fewer, or train longer)",
        lens.len()
    );
    let n = lens.len();
    let take_until = |order: &mut dyn Iterator<Item = usize>| {
        let mut picked = Vec::new();
        let mut total = 0;
        for i in order {
            if total >= transitions {
                break;
            }
            total += lens[i];
            picked.push(i);
        }
        picked
    };
    Ok(match part {
        ReplayPart::First => take_until(&mut (0..n)),
        ReplayPart::Last => {
            let mut picked = take_until(&mut (0..n).rev());
            picked.reverse();
            picked
        }
        ReplayPart::Spread => {
            let pick =
                |k: usize| -> Vec<usize> { (0..k).map(|i| (2 * i + 1) * n / (2 * k)).collect() };
            // k = n picks every episode, which reaches the count (checked above).
            let k = (1..=n)
                .find(|&k| pick(k).iter().map(|&i| lens[i]).sum::<usize>() >= transitions)
                .unwrap_or(n);
            pick(k)
        }
    })
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// The recorded training episode files of a run, `episodes/train-*.json`, in run order.
fn episode_files(run: &SacRun) -> anyhow::Result<Vec<PathBuf>> {
    let dir = run.dir.join("episodes");
    ensure!(
        dir.is_dir(),
        "{} has no episodes/ folder: expert_replay needs the training episodes `lodac behaviour train` records",
        run.dir.display()
    );
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .with_context(|| format!("listing {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.file_name().is_some_and(|n| {
                let n = n.to_string_lossy();
                n.starts_with("train-") && n.ends_with(".json")
            })
        })
        .collect();
    // Zero-padded indices: name order is run order.
    files.sort();
    ensure!(
        !files.is_empty(),
        "{} holds no recorded training episode (train-*.json)",
        dir.display()
    );
    Ok(files)
}

/// Parse and check one recorded training episode (`bytes` of the file at `path`).
fn parse_episode_file(path: &Path, bytes: &[u8], task: &str) -> anyhow::Result<EpisodeFile> {
    let file: EpisodeFile =
        serde_json::from_slice(bytes).with_context(|| format!("parsing {}", path.display()))?;
    ensure!(
        file.format == EPISODE_FORMAT,
        "{}: format `{}`, expected `{EPISODE_FORMAT}`",
        path.display(),
        file.format
    );
    ensure!(
        file.task == task,
        "{}: recorded on task `{}`, not `{task}`",
        path.display(),
        file.task
    );
    Ok(file)
}

/// The recorded training episodes an `expert_replay` dataset is made of ([`select_replay`] over all of
/// the run's), as re-rendering input; records in `info` which files were used and their hash.
pub(crate) fn replay_recordings(
    run: &SacRun,
    task: &str,
    transitions: usize,
    part: ReplayPart,
    info: &mut BehaviourSource,
) -> anyhow::Result<Vec<RecordedEpisode>> {
    let read =
        |path: &Path| std::fs::read(path).with_context(|| format!("reading {}", path.display()));
    let files = episode_files(run)?;
    let mut lens = Vec::with_capacity(files.len());
    for f in &files {
        lens.push(parse_episode_file(f, &read(f)?, task)?.actions.len());
    }
    let picked = select_replay(&lens, transitions, part)?;
    let mut recorded = Vec::with_capacity(picked.len());
    let mut digest = Sha256::new();
    for &i in &picked {
        let path = &files[i];
        let name = path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let bytes = read(path)?;
        digest.update(name.as_bytes());
        digest.update([0u8]);
        digest.update(Sha256::digest(&bytes));
        let file = parse_episode_file(path, &bytes, task)?;
        recorded.push(RecordedEpisode {
            source: path.display().to_string(),
            physics_states: file.physics_states,
            states: file.states,
            actions: file.actions,
            // The task's own reward: a training-time stochastic wrapper is not kept.
            rewards: file.rewards_clean,
            terminated: file.terminated,
        });
        info.episode_files.push(name);
    }
    info.actions = "recorded".into();
    info.replay_part = Some(part.name().into());
    info.episodes_available = Some(files.len());
    info.episodes_sha256 = Some(format!("sha256:{}", hex(&digest.finalize())));
    tracing::info!(
        "expert_replay: {} of {} recorded training episodes ({})",
        picked.len(),
        files.len(),
        part.name()
    );
    Ok(recorded)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn entry(step: u64, ret: f64) -> PolicyIndexEntry {
        PolicyIndexEntry {
            step,
            file: format!("policy-{step:08}.safetensors"),
            eval_return_mean: ret,
            eval_return_std: 0.0,
            eval_returns: vec![ret],
        }
    }

    fn index(returns: &[f64]) -> PolicyIndex {
        PolicyIndex {
            task: "point_mass_risky".into(),
            eval_seeds: vec![1],
            policies: returns
                .iter()
                .enumerate()
                .map(|(i, &r)| entry(100 * (i as u64 + 1), r))
                .collect(),
        }
    }

    #[test]
    fn medium_is_the_earlier_checkpoint_closest_to_half_the_expert() {
        // Expert 800: half is 400; 380 (step 300) is closer than 450 (step 400).
        let idx = index(&[10.0, 200.0, 380.0, 450.0, 700.0, 800.0]);
        assert_eq!(select_expert(&idx).expect("expert").step, 600);
        assert_eq!(select_medium(&idx).expect("medium").step, 300);
        // Not monotone training: a late dip closest to half still wins.
        let idx = index(&[100.0, 900.0, 510.0, 1000.0]);
        assert_eq!(select_medium(&idx).expect("medium").step, 300);
    }

    #[test]
    fn medium_tie_takes_the_earlier_checkpoint() {
        // 300 and 500 are both 100 away from 400.
        let idx = index(&[300.0, 500.0, 800.0]);
        assert_eq!(select_medium(&idx).expect("medium").step, 100);
        let idx = index(&[500.0, 300.0, 800.0]);
        assert_eq!(select_medium(&idx).expect("medium").step, 100);
    }

    #[test]
    fn medium_never_picks_the_expert_itself() {
        // The final policy is not a candidate, even when no earlier one is close to half of it.
        let idx = index(&[0.0, 1000.0]);
        assert_eq!(select_medium(&idx).expect("medium").step, 100);
        let idx = index(&[-20.0, -10.0]);
        // Half of -10 is -5; -20 is the only earlier checkpoint.
        assert_eq!(select_medium(&idx).expect("medium").step, 100);
    }

    #[test]
    fn medium_of_a_single_or_empty_index_is_an_error() {
        let err = select_medium(&index(&[5.0])).expect_err("single");
        assert!(
            err.to_string().contains("only the final checkpoint"),
            "{err}"
        );
        let err = select_medium(&index(&[])).expect_err("empty");
        assert!(err.to_string().contains("no checkpoint"), "{err}");
        assert!(select_expert(&index(&[])).is_err());
    }

    #[test]
    fn replay_parts_pick_enough_episodes_in_run_order() {
        let lens = [10, 10, 10, 10, 10, 10, 10, 10, 10, 10];
        assert_eq!(
            select_replay(&lens, 25, ReplayPart::First).expect("first"),
            vec![0, 1, 2]
        );
        assert_eq!(
            select_replay(&lens, 25, ReplayPart::Last).expect("last"),
            vec![7, 8, 9]
        );
        // Three episodes at the midpoints of three slices of ten.
        assert_eq!(
            select_replay(&lens, 25, ReplayPart::Spread).expect("spread"),
            vec![1, 5, 8]
        );
        assert_eq!(
            select_replay(&lens, 30, ReplayPart::Spread).expect("exact"),
            vec![1, 5, 8]
        );
        assert_eq!(
            select_replay(&lens, 100, ReplayPart::Spread).expect("all"),
            (0..10).collect::<Vec<_>>()
        );
        // Unequal lengths: spread grows k until the picked episodes hold enough.
        let lens = [1, 100, 1, 1];
        assert_eq!(
            select_replay(&lens, 50, ReplayPart::Spread).expect("spread"),
            vec![1, 3]
        );
    }

    #[test]
    fn replay_with_too_few_transitions_is_an_error() {
        let err = select_replay(&[10, 10], 21, ReplayPart::Spread).expect_err("too many");
        let msg = err.to_string();
        assert!(
            msg.contains("20 transitions in 2 training episodes") && msg.contains("21"),
            "{msg}"
        );
        assert!(select_replay(&[10], 0, ReplayPart::First).is_err());
        assert!(select_replay(&[], 1, ReplayPart::Last).is_err());
    }
}
