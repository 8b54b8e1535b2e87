//! The checkpoints before a run's current one, so that a run can go back further than its last good
//! checkpoint (`--resume-from STEP`).
//!
//! A finite-value check catches a NaN one update after the weights went bad, and the pending step of
//! the training loops makes sure the checkpoint it names gave a finite loss. It cannot catch damage
//! that stays finite: one update at a learning rate of 1 moves every weight by about 1 (Adam), and a
//! CQL multiplier or temperature that runs off takes hundreds of updates to overflow. The last good
//! checkpoint is then already ruined, and only an older one helps (docs/reliability.md).
//!
//! Layout: `checkpoints/history/<step>/` holds the files of the checkpoint taken at that step, under
//! their own names (the checkpoint and the files it names, such as an agent's `B_synthetic`). An entry
//! is made of hard links where the file system allows (no bytes are copied), else of copies. That
//! needs every writer of those files to replace them by rename, never to rewrite them in place, which
//! holds for every lodac write (`crate::fs::atomic_write`): the rename leaves the linked bytes as
//! they were. An entry is filled in `.partial-<step>/` and renamed, so that a kill leaves whole
//! entries only. The newest [`KEEP`] entries stay, and one more: the checkpoint a resume with new
//! learning rates started from ([`History::pin`], `history/pinned`), since a rate that ruins a run
//! may take hundreds of updates to show, long after the newest entries were taken.

use std::fs;
use std::io;
use std::path::{Path, PathBuf};

/// How many checkpoints before the current one a run keeps.
pub const KEEP: usize = 2;

/// The `history/` folder of one run's `checkpoints/`.
#[derive(Clone, Debug)]
pub struct History {
    dir: PathBuf,
}

impl History {
    /// The history of the checkpoints in `checkpoints_dir` (nothing is created until an entry is).
    pub fn new(checkpoints_dir: &Path) -> Self {
        Self {
            dir: checkpoints_dir.join("history"),
        }
    }

    /// Its folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The folder of the entry of `step`.
    pub fn entry(&self, step: u64) -> PathBuf {
        self.dir.join(step.to_string())
    }

    /// Keep `files` (a checkpoint of `step` and the files it names, each a plain file) as the entry
    /// of `step`, then drop all but the newest [`KEEP`] entries and the pinned one. An entry of `step` that exists
    /// already is the same checkpoint (a run resumed after a kill redoes the same steps) and is left
    /// as it is.
    pub fn archive(&self, step: u64, files: &[&Path]) -> io::Result<()> {
        let entry = self.entry(step);
        if !entry.is_dir() {
            fs::create_dir_all(&self.dir).map_err(|e| named(&self.dir, e))?;
            let partial = self.dir.join(format!(".partial-{step}"));
            remove_dir_if_present(&partial)?;
            fs::create_dir(&partial).map_err(|e| named(&partial, e))?;
            for file in files {
                let name = file.file_name().ok_or_else(|| {
                    io::Error::new(
                        io::ErrorKind::InvalidInput,
                        format!("{} has no file name", file.display()),
                    )
                })?;
                let to = partial.join(name);
                if fs::hard_link(file, &to).is_err() {
                    fs::copy(file, &to).map_err(|e| named(file, e))?;
                }
            }
            fs::rename(&partial, &entry).map_err(|e| named(&entry, e))?;
        }
        let pinned = self.pinned();
        let steps: Vec<u64> = self
            .steps()?
            .into_iter()
            .filter(|s| Some(*s) != pinned)
            .collect();
        for old in &steps[..steps.len().saturating_sub(KEEP)] {
            remove_dir_if_present(&self.entry(*old))?;
        }
        Ok(())
    }

    /// Keep `files` as the entry of `step` (as [`archive`](Self::archive)) and pin it: it stays
    /// until another step is pinned or a restore drops it. For the checkpoint a resume with new
    /// learning rates starts from.
    pub fn pin(&self, step: u64, files: &[&Path]) -> io::Result<()> {
        fs::create_dir_all(&self.dir).map_err(|e| named(&self.dir, e))?;
        // Written first: the entry pinned before becomes an ordinary one, which the archive's
        // pruning keeps only if it is among the newest. A kill before the entry exists leaves a pin
        // without an entry, which counts as none.
        crate::fs::atomic_write(self.dir.join("pinned"), format!("{step}\n"))?;
        self.archive(step, files)
    }

    /// The pinned step, if any (and if its entry exists).
    pub fn pinned(&self) -> Option<u64> {
        let step = fs::read_to_string(self.dir.join("pinned"))
            .ok()?
            .trim()
            .parse()
            .ok()?;
        self.entry(step).is_dir().then_some(step)
    }

    /// The steps of the entries, ascending (none if the folder does not exist). Folders a killed
    /// archive left (`.partial-*`) are not entries.
    pub fn steps(&self) -> io::Result<Vec<u64>> {
        let entries = match fs::read_dir(&self.dir) {
            Ok(entries) => entries,
            Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(Vec::new()),
            Err(e) => return Err(named(&self.dir, e)),
        };
        let mut steps = Vec::new();
        for entry in entries {
            let entry = entry.map_err(|e| named(&self.dir, e))?;
            if let Some(step) = entry.file_name().to_str().and_then(|n| n.parse().ok())
                && entry.path().is_dir()
            {
                steps.push(step);
            }
        }
        steps.sort_unstable();
        Ok(steps)
    }

    /// Copy the entry of `step` into `into` (each file atomically, so a kill leaves each destination
    /// whole; `last` goes last, so that the checkpoint appears only once the files it names are
    /// there), then drop that entry and every later one: they belong to the run that is being
    /// abandoned, and the resumed run makes its own. Returns the paths written.
    pub fn restore(&self, step: u64, into: &Path, last: &str) -> io::Result<Vec<PathBuf>> {
        let entry = self.entry(step);
        let mut names: Vec<String> = fs::read_dir(&entry)
            .map_err(|e| named(&entry, e))?
            .map(|f| f.map(|f| f.file_name().to_string_lossy().into_owned()))
            .collect::<io::Result<_>>()
            .map_err(|e| named(&entry, e))?;
        names.sort_by_key(|n| (n == last, n.clone()));
        let mut written = Vec::new();
        for name in names {
            let (from, to) = (entry.join(&name), into.join(&name));
            // Streamed: an agent's entry holds its whole B_synthetic buffer.
            let mut source = fs::File::open(&from).map_err(|e| named(&from, e))?;
            crate::fs::atomic_write_with(&to, |file| io::copy(&mut source, file).map(|_| ()))?;
            written.push(to);
        }
        // A pin from `step` on goes with its entry (else a later archive of that step would bring
        // the pin back).
        if self.pinned().is_some_and(|p| p >= step) {
            crate::fs::remove_if_present(self.dir.join("pinned"))
                .map_err(|e| named(&self.dir.join("pinned"), e))?;
        }
        for later in self.steps()?.into_iter().filter(|s| *s >= step) {
            remove_dir_if_present(&self.entry(later))?;
        }
        Ok(written)
    }

    /// "steps 40, 60 (`--resume-from STEP`)", or `None` without entries: for the errors that name
    /// the checkpoints a diverged run can go back to.
    pub fn describe(&self) -> Option<String> {
        let steps = self.steps().ok().filter(|s| !s.is_empty())?;
        let pinned = self.pinned();
        let list: Vec<String> = steps
            .iter()
            .map(|s| {
                if Some(*s) == pinned {
                    format!("{s} (where the last resume with new learning rates started)")
                } else {
                    s.to_string()
                }
            })
            .collect();
        Some(format!(
            "older checkpoints in {}: steps {} (`--resume-from STEP` goes back to one)",
            self.dir.display(),
            list.join(", ")
        ))
    }
}

fn remove_dir_if_present(dir: &Path) -> io::Result<()> {
    match fs::remove_dir_all(dir) {
        Err(e) if e.kind() != io::ErrorKind::NotFound => Err(named(dir, e)),
        _ => Ok(()),
    }
}

fn named(path: &Path, e: io::Error) -> io::Error {
    io::Error::new(e.kind(), format!("{}: {e}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Writes as lodac writes every checkpoint and buffer: to a temporary file renamed over `name`
    /// (an in-place rewrite would change an entry's hard-linked bytes too).
    fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
        let path = dir.join(name);
        crate::fs::atomic_write(&path, text).expect("write");
        path
    }

    #[test]
    fn entries_keep_the_bytes_of_files_replaced_by_rename_and_only_the_newest_stay() {
        let tmp = tempfile::tempdir().expect("tempdir");
        let ck = tmp.path();
        let history = History::new(ck);
        assert!(history.steps().expect("steps").is_empty());
        assert!(history.describe().is_none());
        for step in [10_u64, 20, 30] {
            let current = write(ck, "model.safetensors", &format!("weights {step}"));
            let buffer = write(ck, &format!("buffer-{step}.f32"), &format!("buffer {step}"));
            history
                .archive(step, &[&current, &buffer])
                .expect("archive");
            // The training loop's next checkpoint replaces the current one by rename.
            write(ck, "model.safetensors", "newer");
            fs::remove_file(&buffer).expect("remove");
        }
        assert_eq!(history.steps().expect("steps"), vec![20, 30]);
        let entry = history.entry(20);
        assert_eq!(
            fs::read_to_string(entry.join("model.safetensors")).expect("read"),
            "weights 20"
        );
        assert_eq!(
            fs::read_to_string(entry.join("buffer-20.f32")).expect("read"),
            "buffer 20"
        );
        let text = history.describe().expect("entries");
        assert!(text.contains("steps 20, 30"), "{text}");
    }

    #[test]
    fn the_pinned_entry_outlives_the_newest_ones_until_another_is_pinned() {
        let tmp = tempfile::tempdir().expect("tempdir");
        let ck = tmp.path();
        let history = History::new(ck);
        let current = write(ck, "model.safetensors", "weights 3");
        history.pin(3, &[&current]).expect("pin");
        for step in 4_u64..9 {
            write(ck, "model.safetensors", &format!("weights {step}"));
            history.archive(step, &[&current]).expect("archive");
        }
        assert_eq!(history.pinned(), Some(3));
        assert_eq!(history.steps().expect("steps"), vec![3, 7, 8]);
        let text = history.describe().expect("entries");
        assert!(text.contains("3 (where the last resume"), "{text}");
        // A new pin: 3 is an ordinary entry now, and goes at the next archive.
        write(ck, "model.safetensors", "weights 9");
        history.pin(9, &[&current]).expect("pin");
        assert_eq!(history.steps().expect("steps"), vec![7, 8, 9]);
        // Restoring at or before the pinned step drops the pin with its entry.
        history
            .restore(8, ck, "model.safetensors")
            .expect("restore");
        assert_eq!(history.pinned(), None);
        assert_eq!(history.steps().expect("steps"), vec![7]);
        // ... for good: the same steps archived again are ordinary entries.
        for step in [8_u64, 9, 10] {
            history.archive(step, &[&current]).expect("archive");
        }
        assert_eq!(history.pinned(), None);
        assert_eq!(history.steps().expect("steps"), vec![9, 10]);
    }

    #[test]
    fn an_archive_a_kill_interrupted_is_no_entry_and_is_redone() {
        let tmp = tempfile::tempdir().expect("tempdir");
        let ck = tmp.path();
        let history = History::new(ck);
        let partial = ck.join("history/.partial-5");
        fs::create_dir_all(&partial).expect("mkdir");
        write(&partial, "model.safetensors", "half");
        assert!(history.steps().expect("steps").is_empty());
        let current = write(ck, "model.safetensors", "weights 5");
        history.archive(5, &[&current]).expect("archive");
        assert_eq!(history.steps().expect("steps"), vec![5]);
        assert!(!partial.exists());
        // The same step again (a resumed run) keeps the entry.
        write(ck, "model.safetensors", "weights 5, again");
        history.archive(5, &[&current]).expect("archive");
        assert_eq!(
            fs::read_to_string(history.entry(5).join("model.safetensors")).expect("read"),
            "weights 5"
        );
    }

    #[test]
    fn restoring_an_entry_writes_its_files_and_drops_it_and_every_later_one() {
        let tmp = tempfile::tempdir().expect("tempdir");
        let ck = tmp.path();
        let history = History::new(ck);
        for step in [1_u64, 2] {
            let current = write(ck, "agent.safetensors", &format!("agent {step}"));
            let buffer = write(ck, &format!("synthetic-{step}.f32"), "rows");
            history
                .archive(step, &[&current, &buffer])
                .expect("archive");
        }
        write(ck, "agent.safetensors", "agent 3, diverged");
        let written = history
            .restore(1, ck, "agent.safetensors")
            .expect("restore");
        assert_eq!(
            written.last().and_then(|p| p.file_name()),
            Some(std::ffi::OsStr::new("agent.safetensors"))
        );
        assert_eq!(
            fs::read_to_string(ck.join("agent.safetensors")).expect("read"),
            "agent 1"
        );
        assert!(ck.join("synthetic-1.f32").is_file());
        assert!(history.steps().expect("steps").is_empty());
        let missing = history
            .restore(7, ck, "agent.safetensors")
            .expect_err("no entry of step 7");
        assert!(missing.to_string().contains("history/7"), "{missing}");
    }
}
