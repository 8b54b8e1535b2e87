//! A dataset folder loaded into memory once: episodes sorted by file name, each with its frames in one
//! contiguous buffer.

use std::fs;
use std::path::{Path, PathBuf};

use crate::episode::Episode;
use crate::error::DataError;
use crate::manifest::{MANIFEST_FILE, Manifest};
use crate::npz::read_episode;
use crate::writer::is_partial;

/// A loaded dataset (ours or a V-D4RL folder as distributed).
#[derive(Clone, Debug)]
pub struct Dataset {
    dir: Option<PathBuf>,
    episodes: Vec<Episode>,
    files: Vec<PathBuf>,
    ignored: Vec<PathBuf>,
    manifest: Option<Manifest>,
    /// `offsets[i]` = transitions in episodes `0..i`; one longer than `episodes`.
    offsets: Vec<usize>,
}

impl Dataset {
    /// Load every `*.npz` file of `dir` (sorted by file name) and `manifest.json` if present. Every file
    /// is checked ([`crate::read_episode`]); all episodes must share image size, action dimension and
    /// the optional keys. Other entries (hidden files, sub-folders, anything not `.npz`) are not episodes:
    /// they are listed in [`Dataset::ignored`], never silently read.
    pub fn load(dir: impl AsRef<Path>) -> Result<Self, DataError> {
        let dir = dir.as_ref();
        if is_partial(dir) {
            return Err(DataError::Incomplete {
                dir: dir.to_path_buf(),
            });
        }
        let (files, ignored) = list_episode_files(dir)?;
        let episodes = load_parallel(&files)?;
        let manifest_path = dir.join(MANIFEST_FILE);
        let manifest = if manifest_path.exists() {
            Some(Manifest::read(&manifest_path)?)
        } else {
            None
        };
        let mut dataset = Self::build(episodes, files)?;
        dataset.dir = Some(dir.to_path_buf());
        dataset.ignored = ignored;
        dataset.manifest = manifest;
        Ok(dataset)
    }

    /// The episode files [`Dataset::load`] would read from `dir` (its `*.npz` files sorted by name),
    /// without reading them: for addressing a dataset by its bytes without holding it in memory.
    pub fn episode_files(dir: impl AsRef<Path>) -> Result<Vec<PathBuf>, DataError> {
        let dir = dir.as_ref();
        if is_partial(dir) {
            return Err(DataError::Incomplete {
                dir: dir.to_path_buf(),
            });
        }
        Ok(list_episode_files(dir)?.0)
    }

    /// A dataset of in-memory episodes (e.g. freshly generated), checked like loaded ones. Errors name
    /// the episode as `<episode i>`.
    pub fn from_episodes(episodes: Vec<Episode>) -> Result<Self, DataError> {
        let files = (0..episodes.len())
            .map(|i| PathBuf::from(format!("<episode {i}>")))
            .collect::<Vec<_>>();
        for (episode, path) in episodes.iter().zip(&files) {
            episode.check(path)?;
        }
        if episodes.is_empty() {
            return Err(DataError::InvalidArgument(
                "a dataset needs at least one episode".into(),
            ));
        }
        Self::build(episodes, files)
    }

    fn build(episodes: Vec<Episode>, files: Vec<PathBuf>) -> Result<Self, DataError> {
        if let Some(first) = episodes.first() {
            for (episode, path) in episodes.iter().zip(&files).skip(1) {
                let differs = |what: &str, a: String, b: String| DataError::Inconsistent {
                    path: path.clone(),
                    message: format!("{what} is {a} but {} has {b}", files[0].display()),
                };
                if (episode.height, episode.width) != (first.height, first.width) {
                    return Err(differs(
                        "image size",
                        format!("{}x{}", episode.height, episode.width),
                        format!("{}x{}", first.height, first.width),
                    ));
                }
                if episode.action_dim != first.action_dim {
                    return Err(differs(
                        "action dimension",
                        episode.action_dim.to_string(),
                        first.action_dim.to_string(),
                    ));
                }
                let opt = |o: Option<usize>| o.map_or("none".to_string(), |d| d.to_string());
                let state = |e: &Episode| e.state.as_ref().map(|_| e.state_dim);
                if state(episode) != state(first) {
                    return Err(differs(
                        "key `state` (dimension)",
                        opt(state(episode)),
                        opt(state(first)),
                    ));
                }
                let physics = |e: &Episode| e.physics.as_ref().map(|_| e.physics_dim);
                if physics(episode) != physics(first) {
                    return Err(differs(
                        "key `physics` (dimension)",
                        opt(physics(episode)),
                        opt(physics(first)),
                    ));
                }
                if episode.reward_clean.is_some() != first.reward_clean.is_some() {
                    return Err(differs(
                        "key `reward_clean` presence",
                        episode.reward_clean.is_some().to_string(),
                        first.reward_clean.is_some().to_string(),
                    ));
                }
            }
        }
        let mut offsets = Vec::with_capacity(episodes.len() + 1);
        offsets.push(0);
        for episode in &episodes {
            offsets.push(offsets[offsets.len() - 1] + episode.transitions());
        }
        Ok(Self {
            dir: None,
            episodes,
            files,
            ignored: Vec::new(),
            manifest: None,
            offsets,
        })
    }

    /// The folder it was loaded from (`None` for [`Dataset::from_episodes`]).
    pub fn dir(&self) -> Option<&Path> {
        self.dir.as_deref()
    }

    /// The episodes, in file-name order.
    pub fn episodes(&self) -> &[Episode] {
        &self.episodes
    }

    /// Mutable episodes, e.g. for [`crate::relabel`]; call [`Dataset::recheck`] after changing shapes.
    pub fn episodes_mut(&mut self) -> &mut [Episode] {
        &mut self.episodes
    }

    /// Check every episode again (after in-place edits).
    pub fn recheck(&self) -> Result<(), DataError> {
        self.episodes
            .iter()
            .zip(&self.files)
            .try_for_each(|(e, p)| e.check(p))
    }

    /// The file of each episode (parallel to [`Dataset::episodes`]).
    pub fn files(&self) -> &[PathBuf] {
        &self.files
    }

    /// Entries of the folder that are not episodes and were not read.
    pub fn ignored(&self) -> &[PathBuf] {
        &self.ignored
    }

    /// The parsed `manifest.json`, if the folder has one (V-D4RL folders do not).
    pub fn manifest(&self) -> Option<&Manifest> {
        self.manifest.as_ref()
    }

    /// Number of episodes.
    pub fn num_episodes(&self) -> usize {
        self.episodes.len()
    }

    /// Number of transitions, `sum(T - 1)` (Dreamer's `count_episodes` convention).
    pub fn num_transitions(&self) -> usize {
        self.offsets[self.offsets.len() - 1]
    }

    /// Number of rows, `sum(T)`.
    pub fn num_rows(&self) -> usize {
        self.episodes.iter().map(Episode::len).sum()
    }

    fn first(&self) -> &Episode {
        // `build` is only reached with at least one episode (load lists at least one file).
        &self.episodes[0]
    }

    /// Image `(H, W)`.
    pub fn image_size(&self) -> (usize, usize) {
        (self.first().height, self.first().width)
    }

    /// Action dimension `A`.
    pub fn action_dim(&self) -> usize {
        self.first().action_dim
    }

    /// State dimension `S`, if `state` is recorded.
    pub fn state_dim(&self) -> Option<usize> {
        self.first().state.as_ref().map(|_| self.first().state_dim)
    }

    /// Whether `reward_clean` is recorded.
    pub fn has_reward_clean(&self) -> bool {
        self.first().reward_clean.is_some()
    }

    /// `(episode, t)` of global transition `index` (`t -> t + 1` within the episode).
    pub fn locate(&self, index: usize) -> Option<(usize, usize)> {
        if index >= self.num_transitions() {
            return None;
        }
        // The last offset <= index; episodes of one row have no transitions and are skipped by
        // partition_point's "<=".
        let episode = self.offsets.partition_point(|&o| o <= index) - 1;
        Some((episode, index - self.offsets[episode]))
    }

    /// Undiscounted return of every episode, of `reward` (sum of rows 1..).
    pub fn returns(&self) -> Vec<f64> {
        self.episodes.iter().map(Episode::episode_return).collect()
    }

    /// The clean reward of every transition (rows 1.. of `reward_clean`, or of `reward` if not recorded),
    /// in episode order; the input of [`crate::calibrate_r_bar`].
    pub fn clean_rewards(&self) -> Vec<f32> {
        crate::relabel::clean_rewards(&self.episodes)
    }

    /// Bytes held by the episode arrays (the raw size; RSS should be close to it).
    pub fn memory_bytes(&self) -> usize {
        self.episodes.iter().map(Episode::memory_bytes).sum()
    }
}

/// The `.npz` files of `dir` sorted by file name, and the other entries.
fn list_episode_files(dir: &Path) -> Result<(Vec<PathBuf>, Vec<PathBuf>), DataError> {
    let entries = fs::read_dir(dir).map_err(|e| DataError::io(dir, e))?;
    let mut files = Vec::new();
    let mut others = Vec::new();
    for entry in entries {
        let entry = entry.map_err(|e| DataError::io(dir, e))?;
        let path = entry.path();
        let name = entry.file_name().to_string_lossy().into_owned();
        let is_file = entry
            .file_type()
            .map_err(|e| DataError::io(&path, e))?
            .is_file()
            || path.is_file();
        if is_file && !name.starts_with('.') && name.ends_with(".npz") {
            files.push(path);
        } else if name != MANIFEST_FILE {
            others.push(path);
        }
    }
    files.sort_by(|a, b| a.file_name().cmp(&b.file_name()));
    others.sort();
    if files.is_empty() {
        let has_manifest = dir.join(MANIFEST_FILE).exists();
        if others.is_empty() && !has_manifest {
            return Err(DataError::EmptyFolder {
                dir: dir.to_path_buf(),
            });
        }
        let example = others.first().and_then(|p| p.file_name()).map_or_else(
            || MANIFEST_FILE.to_string(),
            |n| n.to_string_lossy().into_owned(),
        );
        return Err(DataError::NoEpisodes {
            dir: dir.to_path_buf(),
            found: others.len() + usize::from(has_manifest),
            example,
        });
    }
    Ok((files, others))
}

/// Read `files` on a few threads (decompression is CPU-bound); the result keeps the files' order and the
/// error reported is the first failing file in that order.
fn load_parallel(files: &[PathBuf]) -> Result<Vec<Episode>, DataError> {
    let threads = std::thread::available_parallelism()
        .map_or(1, |n| n.get())
        .clamp(1, 8)
        .min(files.len());
    if threads <= 1 {
        return files.iter().map(|f| read_episode(f)).collect();
    }
    let mut results: Vec<Option<Result<Episode, DataError>>> = Vec::new();
    results.resize_with(files.len(), || None);
    std::thread::scope(|scope| {
        let chunks: Vec<_> = results.chunks_mut(files.len().div_ceil(threads)).collect();
        let mut start = 0;
        for chunk in chunks {
            let begin = start;
            start += chunk.len();
            scope.spawn(move || {
                for (slot, file) in chunk.iter_mut().zip(&files[begin..]) {
                    let result = read_episode(file);
                    let failed = result.is_err();
                    *slot = Some(result);
                    if failed {
                        break;
                    }
                }
            });
        }
    });
    let mut episodes = Vec::with_capacity(files.len());
    for (slot, file) in results.into_iter().zip(files) {
        match slot {
            Some(Ok(episode)) => episodes.push(episode),
            Some(Err(e)) => return Err(e),
            // A thread stops at its first error; that error comes earlier in file order.
            None => {
                return Err(DataError::InvalidArgument(format!(
                    "{}: not loaded (a loader thread stopped early)",
                    file.display()
                )));
            }
        }
    }
    Ok(episodes)
}
