//! An experiment grid's results: per-cell numbers, the interquartile mean over seeds with stratified
//! bootstrap confidence intervals (Agarwal et al. 2021, as rliable computes them), and the paper's
//! Tables 1-4 in Markdown, CSV and LaTeX, with the paper's own numbers beside ours.
//!
//! A cell is one (reward, dataset, algorithm, seed) evaluation. Tables 1 (stochastic) and 2
//! (deterministic) give, per dataset and algorithm, the IQM over seeds of the normalized mean and
//! normalized CVaR_0.7 (0 = random, 100 = expert on the deterministic reward); Tables 4 (stochastic)
//! and 3 (deterministic) give every seed's raw mean and CVaR_0.7.

use std::collections::BTreeMap;

use lodac_core::stats::{self, ConfidenceInterval, StatsError};
use rand::Rng;
use serde::{Deserialize, Serialize};

/// rliable's number of bootstrap resamples.
pub const BOOTSTRAP_RESAMPLES: usize = 50_000;
/// rliable's confidence level.
pub const CONFIDENCE: f64 = 0.95;

/// One evaluated cell of a grid.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct CellResult {
    /// `stochastic` or `deterministic`: the reward the agent was trained on and is scored with.
    pub reward: String,
    /// Dataset name, e.g. `medium`.
    pub dataset: String,
    /// Algorithm name, e.g. `lodac`.
    pub algo: String,
    /// The seed.
    pub seed: u64,
    /// Episodes evaluated.
    pub episodes: usize,
    /// Mean return.
    pub mean: f64,
    /// CVaR_0.7 of the returns.
    pub cvar_0_7: f64,
    /// Normalized mean (0 = random, 100 = expert), when the dataset has reference returns.
    pub normalized_mean: Option<f64>,
    /// Normalized CVaR_0.7.
    pub normalized_cvar_0_7: Option<f64>,
    /// Every episode's return.
    pub returns: Vec<f64>,
}

/// The IQM over seeds of one (reward, dataset, algorithm), with 95% stratified-bootstrap intervals.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Aggregate {
    /// `stochastic` or `deterministic`.
    pub reward: String,
    /// Dataset name.
    pub dataset: String,
    /// Algorithm name.
    pub algo: String,
    /// Seeds aggregated.
    pub seeds: usize,
    /// The scores are normalized (every seed had reference returns); else raw returns.
    pub normalized: bool,
    /// IQM of the (normalized) mean returns.
    pub mean: ConfidenceInterval,
    /// IQM of the (normalized) CVaR_0.7.
    pub cvar_0_7: ConfidenceInterval,
}

/// The IQM, with its stratified-bootstrap interval, of `scores` (one per seed; the single stratum of a
/// per-task aggregate).
fn iqm_ci<R: Rng + ?Sized>(scores: &[f64], rng: &mut R) -> Result<ConfidenceInterval, StatsError> {
    stats::stratified_bootstrap_ci(
        &[scores],
        stats::pooled_iqm,
        BOOTSTRAP_RESAMPLES,
        CONFIDENCE,
        rng,
    )
}

/// Aggregate `cells` per (reward, dataset, algorithm), in the order they first appear. The bootstrap
/// draws from `rng` in that order, so the same cells and generator give the same intervals.
pub fn aggregate<R: Rng + ?Sized>(
    cells: &[CellResult],
    rng: &mut R,
) -> Result<Vec<Aggregate>, StatsError> {
    let mut order: Vec<(String, String, String)> = Vec::new();
    let mut groups: BTreeMap<(String, String, String), Vec<&CellResult>> = BTreeMap::new();
    for c in cells {
        let key = (c.reward.clone(), c.dataset.clone(), c.algo.clone());
        if !groups.contains_key(&key) {
            order.push(key.clone());
        }
        groups.entry(key).or_default().push(c);
    }
    let mut out = Vec::new();
    for key in order {
        let group = &groups[&key];
        let normalized = group
            .iter()
            .all(|c| c.normalized_mean.is_some() && c.normalized_cvar_0_7.is_some());
        let (means, cvars): (Vec<f64>, Vec<f64>) = group
            .iter()
            .map(
                |c| match (normalized, c.normalized_mean, c.normalized_cvar_0_7) {
                    (true, Some(m), Some(v)) => (m, v),
                    _ => (c.mean, c.cvar_0_7),
                },
            )
            .unzip();
        out.push(Aggregate {
            reward: key.0,
            dataset: key.1,
            algo: key.2,
            seeds: group.len(),
            normalized,
            mean: iqm_ci(&means, rng)?,
            cvar_0_7: iqm_ci(&cvars, rng)?,
        });
    }
    Ok(out)
}

/// A (mean, CVaR_0.7) pair from the paper.
pub type PaperPair = [f64; 2];

/// The paper's numbers (its Tables 1-4), as stored in `experiments/paper-numbers.toml`.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PaperNumbers {
    /// Where the numbers come from.
    pub source: String,
    /// The task the paper's tables are on.
    pub task: String,
    /// Normalized (IQM) numbers: reward -> dataset -> algorithm -> (mean, CVaR_0.7) (Tables 1, 2).
    pub normalized: BTreeMap<String, BTreeMap<String, BTreeMap<String, PaperPair>>>,
    /// Raw per-seed numbers: reward -> dataset -> algorithm -> one (mean, CVaR_0.7) per seed (Tables 3,
    /// 4).
    pub raw: BTreeMap<String, BTreeMap<String, BTreeMap<String, Vec<PaperPair>>>>,
}

impl PaperNumbers {
    fn normalized(&self, reward: &str, dataset: &str, algo: &str) -> Option<PaperPair> {
        self.normalized
            .get(reward)?
            .get(dataset)?
            .get(algo)
            .copied()
    }

    fn raw(&self, reward: &str, dataset: &str, algo: &str, run: usize) -> Option<PaperPair> {
        self.raw
            .get(reward)?
            .get(dataset)?
            .get(algo)?
            .get(run)
            .copied()
    }
}

/// A table of strings, written as Markdown or LaTeX.
#[derive(Clone, Debug, PartialEq)]
pub struct Table {
    /// Caption.
    pub title: String,
    /// Column names.
    pub header: Vec<String>,
    /// Rows, each as long as the header.
    pub rows: Vec<Vec<String>>,
}

impl Table {
    /// A GitHub-flavoured Markdown table under a bold caption.
    pub fn markdown(&self) -> String {
        let mut s = format!("**{}**\n\n| {} |\n|", self.title, self.header.join(" | "));
        for _ in &self.header {
            s += "---|";
        }
        s += "\n";
        for row in &self.rows {
            s += &format!("| {} |\n", row.join(" | "));
        }
        s
    }

    /// A LaTeX `table` with a `tabular` (booktabs rules).
    pub fn latex(&self) -> String {
        let escape = |x: &str| {
            x.replace('\\', "\\textbackslash{}")
                .replace('_', "\\_")
                .replace('%', "\\%")
                .replace('&', "\\&")
                .replace('#', "\\#")
        };
        let cols = "l".repeat(2) + &"r".repeat(self.header.len().saturating_sub(2));
        let mut s =
            format!("\\begin{{table}}[t]\n\\centering\n\\begin{{tabular}}{{{cols}}}\n\\toprule\n");
        s += &self
            .header
            .iter()
            .map(|h| escape(h))
            .collect::<Vec<_>>()
            .join(" & ");
        s += " \\\\\n\\midrule\n";
        for row in &self.rows {
            s += &row
                .iter()
                .map(|c| escape(c))
                .collect::<Vec<_>>()
                .join(" & ");
            s += " \\\\\n";
        }
        s += &format!(
            "\\bottomrule\n\\end{{tabular}}\n\\caption{{{}}}\n\\end{{table}}\n",
            escape(&self.title)
        );
        s
    }
}

/// `12.3 [10.1, 14.0]`.
fn with_interval(ci: &ConfidenceInterval) -> String {
    format!("{:.2} [{:.2}, {:.2}]", ci.estimate, ci.lower, ci.upper)
}

fn paper_cell(x: Option<f64>) -> String {
    x.map_or("-".into(), |v| format!("{v}"))
}

/// The paper's table numbers: 1 and 2 for the normalized IQMs, 4 and 3 for the raw per-seed returns, of
/// the stochastic and the deterministic reward.
pub fn table_number(reward: &str, raw: bool) -> u32 {
    match (reward == "stochastic", raw) {
        (true, false) => 1,
        (false, false) => 2,
        (false, true) => 3,
        (true, true) => 4,
    }
}

/// Table 1 or 2 in the paper's layout (dataset, algorithm, mean, CVaR_0.7), our IQM with its 95%
/// interval beside the paper's number. `datasets` and `algos` give the row order.
pub fn normalized_table(
    reward: &str,
    datasets: &[String],
    algos: &[String],
    aggregates: &[Aggregate],
    paper: Option<&PaperNumbers>,
) -> Table {
    let mut rows = Vec::new();
    let mut all_normalized = true;
    for d in datasets {
        for a in algos {
            let ours = aggregates
                .iter()
                .find(|g| g.reward == reward && &g.dataset == d && &g.algo == a);
            let theirs = paper.and_then(|p| p.normalized(reward, d, a));
            all_normalized &= ours.is_none_or(|g| g.normalized);
            rows.push(vec![
                d.clone(),
                a.clone(),
                ours.map_or("-".into(), |g| with_interval(&g.mean)),
                ours.map_or("-".into(), |g| with_interval(&g.cvar_0_7)),
                ours.map_or("0".into(), |g| g.seeds.to_string()),
                paper_cell(theirs.map(|p| p[0])),
                paper_cell(theirs.map(|p| p[1])),
            ]);
        }
    }
    let scale = if all_normalized { "normalized" } else { "raw" };
    Table {
        title: format!(
            "Table {}: {reward} reward, {scale} scores, IQM over seeds [95% stratified-bootstrap CI]",
            table_number(reward, false)
        ),
        header: [
            "Dataset type",
            "Algorithm",
            "Mean",
            "CVaR_0.7",
            "seeds",
            "paper Mean",
            "paper CVaR_0.7",
        ]
        .map(String::from)
        .to_vec(),
        rows,
    }
}

/// Table 3 or 4 in the paper's layout: one row per algorithm and run (seeds in `seeds` order), for each
/// dataset the raw mean and CVaR_0.7, ours beside the paper's.
pub fn raw_table(
    reward: &str,
    datasets: &[String],
    algos: &[String],
    seeds: &[u64],
    cells: &[CellResult],
    paper: Option<&PaperNumbers>,
) -> Table {
    let mut header = vec!["Algorithm".to_string(), "seed".to_string()];
    for d in datasets {
        for what in ["Mean", "CVaR_0.7", "paper Mean", "paper CVaR_0.7"] {
            header.push(format!("{d} {what}"));
        }
    }
    let runs = seeds.len().max(
        paper
            .and_then(|p| p.raw.get(reward))
            .map_or(0, |by_dataset| {
                by_dataset
                    .values()
                    .flat_map(|by_algo| by_algo.values().map(Vec::len))
                    .max()
                    .unwrap_or(0)
            }),
    );
    let mut rows = Vec::new();
    for a in algos {
        for run in 0..runs {
            let seed = seeds.get(run);
            let mut row = vec![a.clone(), seed.map_or("-".into(), u64::to_string)];
            for d in datasets {
                let ours = seed.and_then(|&s| {
                    cells.iter().find(|c| {
                        c.reward == reward && &c.dataset == d && &c.algo == a && c.seed == s
                    })
                });
                let theirs = paper.and_then(|p| p.raw(reward, d, a, run));
                row.push(ours.map_or("-".into(), |c| format!("{:.1}", c.mean)));
                row.push(ours.map_or("-".into(), |c| format!("{:.1}", c.cvar_0_7)));
                row.push(paper_cell(theirs.map(|p| p[0])));
                row.push(paper_cell(theirs.map(|p| p[1])));
            }
            rows.push(row);
        }
    }
    Table {
        title: format!(
            "Table {}: {reward} reward, raw returns per seed (the paper's runs in its row order)",
            table_number(reward, true)
        ),
        header,
        rows,
    }
}

/// CSV of the aggregates (Tables 1 and 2 as data), with the paper's numbers.
pub fn aggregates_csv(aggregates: &[Aggregate], paper: Option<&PaperNumbers>) -> String {
    let mut s = String::from(
        "reward,dataset,algo,seeds,normalized,mean_iqm,mean_lower,mean_upper,cvar_0_7_iqm,cvar_0_7_lower,cvar_0_7_upper,paper_mean,paper_cvar_0_7\n",
    );
    for g in aggregates {
        let theirs = paper.and_then(|p| p.normalized(&g.reward, &g.dataset, &g.algo));
        s += &format!(
            "{},{},{},{},{},{},{},{},{},{},{},{},{}\n",
            g.reward,
            g.dataset,
            g.algo,
            g.seeds,
            g.normalized,
            g.mean.estimate,
            g.mean.lower,
            g.mean.upper,
            g.cvar_0_7.estimate,
            g.cvar_0_7.lower,
            g.cvar_0_7.upper,
            theirs.map_or(String::new(), |p| p[0].to_string()),
            theirs.map_or(String::new(), |p| p[1].to_string()),
        );
    }
    s
}

/// CSV of every cell (Tables 3 and 4 as data).
pub fn cells_csv(cells: &[CellResult]) -> String {
    let mut s = String::from(
        "reward,dataset,algo,seed,episodes,mean,cvar_0_7,normalized_mean,normalized_cvar_0_7\n",
    );
    let opt = |x: Option<f64>| x.map_or(String::new(), |v| v.to_string());
    for c in cells {
        s += &format!(
            "{},{},{},{},{},{},{},{},{}\n",
            c.reward,
            c.dataset,
            c.algo,
            c.seed,
            c.episodes,
            c.mean,
            c.cvar_0_7,
            opt(c.normalized_mean),
            opt(c.normalized_cvar_0_7)
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn cell(algo: &str, seed: u64, mean: f64, cvar: f64) -> CellResult {
        CellResult {
            reward: "stochastic".into(),
            dataset: "medium".into(),
            algo: algo.into(),
            seed,
            episodes: 2,
            mean,
            cvar_0_7: cvar,
            normalized_mean: Some(mean / 10.0),
            normalized_cvar_0_7: Some(cvar / 10.0),
            returns: vec![mean, mean],
        }
    }

    #[test]
    fn aggregate_is_the_iqm_of_the_normalized_scores_with_an_interval_around_it() {
        // Four seeds: the IQM is the mean of the middle two (scipy.stats.trim_mean(x, 0.25)).
        let cells: Vec<_> = [(0, 100.0), (1, 300.0), (2, 200.0), (3, 900.0)]
            .into_iter()
            .map(|(s, m)| cell("lodac", s, m, m / 2.0))
            .collect();
        let mut rng = rand::rngs::StdRng::seed_from_u64(0);
        let g = aggregate(&cells, &mut rng).expect("aggregate");
        assert_eq!(g.len(), 1);
        assert!(g[0].normalized);
        assert_eq!(g[0].seeds, 4);
        assert!((g[0].mean.estimate - 25.0).abs() < 1e-12);
        assert!((g[0].cvar_0_7.estimate - 12.5).abs() < 1e-12);
        // Every resample's IQM lies within the data's range, and the interval holds the estimate.
        assert!(g[0].mean.lower >= 10.0 && g[0].mean.upper <= 90.0);
        assert!(g[0].mean.lower <= 25.0 && 25.0 <= g[0].mean.upper);
        // Same generator state, same intervals.
        let mut again = rand::rngs::StdRng::seed_from_u64(0);
        let h = aggregate(&cells, &mut again).expect("aggregate");
        assert_eq!(g[0].mean, h[0].mean);
    }

    #[test]
    fn a_seed_without_references_makes_the_group_raw() {
        let mut cells = vec![
            cell("lompo", 0, 100.0, 50.0),
            cell("lompo", 1, 300.0, 100.0),
        ];
        cells[1].normalized_mean = None;
        let mut rng = rand::rngs::StdRng::seed_from_u64(0);
        let g = aggregate(&cells, &mut rng).expect("aggregate");
        assert!(!g[0].normalized);
        // Fewer than four values: the plain mean.
        assert!((g[0].mean.estimate - 200.0).abs() < 1e-12);
    }

    #[test]
    fn tables_put_the_paper_beside_ours_and_mark_missing_cells() {
        let cells = vec![cell("lodac", 0, 300.0, 200.0)];
        let mut rng = rand::rngs::StdRng::seed_from_u64(0);
        let g = aggregate(&cells, &mut rng).expect("aggregate");
        let mut paper = PaperNumbers::default();
        paper
            .normalized
            .entry("stochastic".into())
            .or_default()
            .entry("medium".into())
            .or_default()
            .insert("lodac".into(), [27.85, 21.37]);
        paper
            .raw
            .entry("stochastic".into())
            .or_default()
            .entry("medium".into())
            .or_default()
            .insert("lodac".into(), vec![[299.0, 244.0], [287.0, 235.0]]);
        let datasets = vec!["medium".to_string()];
        let algos = vec!["lodac".to_string(), "lompo".to_string()];
        let t = normalized_table("stochastic", &datasets, &algos, &g, Some(&paper));
        assert!(t.title.starts_with("Table 1"));
        assert_eq!(t.rows[0][2], "30.00 [30.00, 30.00]");
        assert_eq!(t.rows[0][5], "27.85");
        assert_eq!(t.rows[1][2], "-", "lompo has no cell");
        assert_eq!(t.rows[1][4], "0");
        let raw = raw_table("stochastic", &datasets, &algos, &[0], &cells, Some(&paper));
        assert!(raw.title.starts_with("Table 4"));
        // Two paper runs: two rows per algorithm, the second without a seed of ours.
        assert_eq!(raw.rows.len(), 4);
        assert_eq!(raw.rows[0][2..6], ["300.0", "200.0", "299", "244"]);
        assert_eq!(raw.rows[1][1], "-");
        assert_eq!(raw.rows[1][4], "287");
        let md = t.markdown();
        assert!(md.contains("| medium | lodac | 30.00 [30.00, 30.00] |"));
        let tex = t.latex();
        assert!(tex.contains("CVaR\\_0.7") && tex.contains("\\toprule"));
        let csv = aggregates_csv(&g, Some(&paper));
        assert!(
            csv.lines()
                .nth(1)
                .is_some_and(|l| l.ends_with(",27.85,21.37"))
        );
    }
}
