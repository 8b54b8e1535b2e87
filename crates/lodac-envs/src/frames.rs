//! Rendering rollouts to PNG frames and a contact sheet, for `lodac envs render` and for eyeballing tasks.

use std::path::{Path, PathBuf};

use lodac_core::env::{EnvError, Observation};

use crate::config::EnvConfig;
use crate::registry::make;
use crate::runner::random_policy;
use crate::{cartpole_swingup, point_mass_risky};

/// A boxed stateful policy.
type PolicyFn = Box<dyn FnMut(&Observation) -> Vec<f32>>;

/// Which policy drives a rendered rollout.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FramePolicy {
    /// Uniform random actions, seeded from the rollout seed.
    Random,
    /// The task's scripted policy ([`scripted_policy`]).
    Scripted,
}

/// The scripted policy of a task, reading the low-dimensional state: `point_mass_risky` takes the safe
/// detour ([`point_mass_risky::detour_policy`]), `cartpole_swingup` swings up
/// ([`cartpole_swingup::swingup_policy`]). `None` for tasks without one.
pub fn scripted_policy(task: &str) -> Option<fn(&Observation) -> Vec<f32>> {
    match task {
        point_mass_risky::NAME => Some(point_mass_risky::detour_policy),
        cartpole_swingup::NAME => Some(cartpole_swingup::swingup_policy),
        #[cfg(feature = "mujoco")]
        crate::walker_walk::NAME => Some(crate::walker_walk::stand_policy),
        _ => None,
    }
}

/// A scripted policy reading the low-dimensional state.
pub type ScriptedPolicy = fn(&Observation) -> Vec<f32>;

/// The scripted policies a task offers for mixed behaviour data: `point_mass_risky` the risky straight
/// path and the safe detour (so that an offline agent has both to choose from), the other tasks their one
/// [`scripted_policy`]. Empty for tasks without one.
pub fn scripted_variants(task: &str) -> Vec<(&'static str, ScriptedPolicy)> {
    match task {
        point_mass_risky::NAME => vec![
            ("straight", point_mass_risky::straight_policy),
            ("detour", point_mass_risky::detour_policy),
        ],
        _ => scripted_policy(task)
            .map(|p| vec![("scripted", p)])
            .unwrap_or_default(),
    }
}

/// Rendered frames of one rollout.
#[derive(Debug, Clone, PartialEq)]
pub struct Frames {
    /// Frame width in pixels.
    pub width: usize,
    /// Frame height in pixels.
    pub height: usize,
    /// `steps + 1` frames (or fewer if the episode ended), `H x W x 3` RGB each: after the reset, then after
    /// each agent step.
    pub frames: Vec<Vec<u8>>,
    /// The reward of each step.
    pub rewards: Vec<f32>,
}

/// Errors of writing frames.
#[derive(Debug, thiserror::Error)]
pub enum FramesError {
    /// The rollout failed.
    #[error(transparent)]
    Env(#[from] EnvError),
    /// Writing a file failed.
    #[error("writing {path}: {source}")]
    Write {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: image::ImageError,
    },
    /// Creating the folder failed.
    #[error("creating {path}: {error}")]
    Io {
        /// The folder.
        path: PathBuf,
        /// The cause (in the message, so not also a `source`).
        error: std::io::Error,
    },
}

/// Rolls out `steps` agent steps of `task` (wrapped per `config`) from reset seed `seed` and keeps every
/// frame. Stops early when the episode ends.
pub fn render_frames(
    task: &str,
    config: &EnvConfig,
    steps: usize,
    seed: u64,
    policy: FramePolicy,
) -> Result<Frames, EnvError> {
    let mut env = make(task, config)?;
    let spec = env.observation_spec();
    let dim = env.action_spec().dim;
    let mut act: PolicyFn = match policy {
        FramePolicy::Random => Box::new(random_policy(dim, seed)),
        FramePolicy::Scripted => {
            let p = scripted_policy(task).ok_or_else(|| EnvError::Unavailable {
                task: task.to_string(),
                reason: "it has no scripted policy; use the random policy".into(),
            })?;
            Box::new(p)
        }
    };
    let mut obs = env.reset(seed)?;
    let mut frames = vec![obs.image.clone()];
    let mut rewards = Vec::new();
    for _ in 0..steps {
        let step = env.step(&act(&obs))?;
        rewards.push(step.reward);
        frames.push(step.obs.image.clone());
        let done = step.done();
        obs = step.obs;
        if done {
            break;
        }
    }
    Ok(Frames {
        width: spec.width,
        height: spec.height,
        frames,
        rewards,
    })
}

/// A grid of at most `max_frames` frames evenly spaced over the rollout, `columns` per row, with a 1-pixel
/// white gutter: `(width, height, RGB bytes)`.
pub fn contact_sheet(
    frames: &Frames,
    columns: usize,
    max_frames: usize,
) -> (usize, usize, Vec<u8>) {
    let n_all = frames.frames.len();
    let n = n_all.min(max_frames.max(1));
    let picks: Vec<usize> = if n <= 1 {
        (0..n).collect()
    } else {
        (0..n).map(|i| i * (n_all - 1) / (n - 1)).collect()
    };
    let cols = columns.clamp(1, n.max(1));
    let rows = n.div_ceil(cols).max(1);
    let (fw, fh) = (frames.width, frames.height);
    let width = cols * (fw + 1) + 1;
    let height = rows * (fh + 1) + 1;
    let mut out = vec![255u8; width * height * 3];
    for (k, &idx) in picks.iter().enumerate() {
        let (r, c) = (k / cols, k % cols);
        let (x0, y0) = (1 + c * (fw + 1), 1 + r * (fh + 1));
        let frame = &frames.frames[idx];
        for y in 0..fh {
            let src = &frame[y * fw * 3..(y + 1) * fw * 3];
            let dst = ((y0 + y) * width + x0) * 3;
            out[dst..dst + fw * 3].copy_from_slice(src);
        }
    }
    (width, height, out)
}

fn write_png(path: &Path, width: usize, height: usize, rgb: &[u8]) -> Result<(), FramesError> {
    image::save_buffer(
        path,
        rgb,
        width as u32,
        height as u32,
        image::ExtendedColorType::Rgb8,
    )
    .map_err(|source| FramesError::Write {
        path: path.to_path_buf(),
        source,
    })
}

/// What [`write_frames`] wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct WrittenFrames {
    /// The frame files, `frame_0000.png`, ..., in order.
    pub frames: Vec<PathBuf>,
    /// The contact sheet, `contact_sheet.png`.
    pub contact_sheet: PathBuf,
}

/// Writes every frame as `frame_NNNN.png` and a contact sheet of up to 40 frames (10 per row) as
/// `contact_sheet.png` into `dir` (created if missing).
pub fn write_frames(frames: &Frames, dir: &Path) -> Result<WrittenFrames, FramesError> {
    std::fs::create_dir_all(dir).map_err(|error| FramesError::Io {
        path: dir.to_path_buf(),
        error,
    })?;
    let mut paths = Vec::with_capacity(frames.frames.len());
    for (i, f) in frames.frames.iter().enumerate() {
        let path = dir.join(format!("frame_{i:04}.png"));
        write_png(&path, frames.width, frames.height, f)?;
        paths.push(path);
    }
    let (w, h, sheet) = contact_sheet(frames, 10, 40);
    let contact_sheet = dir.join("contact_sheet.png");
    write_png(&contact_sheet, w, h, &sheet)?;
    Ok(WrittenFrames {
        frames: paths,
        contact_sheet,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn renders_and_writes_frames_and_sheet() {
        let dir = tempfile::tempdir().expect("tempdir");
        for task in ["point_mass_risky", "cartpole_swingup"] {
            let frames = render_frames(task, &EnvConfig::default(), 12, 3, FramePolicy::Scripted)
                .expect("render");
            assert_eq!(frames.frames.len(), 13);
            assert!(frames.frames.iter().all(|f| f.len() == 64 * 64 * 3));
            let out = dir.path().join(task);
            let written = write_frames(&frames, &out).expect("write");
            assert_eq!(written.frames.len(), 13);
            let sheet = image::open(&written.contact_sheet)
                .expect("open sheet")
                .to_rgb8();
            assert_eq!(sheet.width() as usize, 10 * 65 + 1);
            assert_eq!(sheet.height() as usize, 2 * 65 + 1);
            let first = image::open(&written.frames[0])
                .expect("open frame")
                .to_rgb8();
            assert_eq!(first.as_raw(), &frames.frames[0]);
        }
        let frames = render_frames(
            "cartpole_swingup",
            &EnvConfig::default(),
            5,
            3,
            FramePolicy::Random,
        )
        .expect("random");
        assert_eq!(frames.rewards.len(), 5);
    }

    /// What `lodac env render walker_walk` does.
    #[cfg(feature = "mujoco")]
    #[test]
    fn renders_walker_frames() {
        let dir = tempfile::tempdir().expect("tempdir");
        for policy in [FramePolicy::Scripted, FramePolicy::Random] {
            let frames =
                render_frames("walker_walk", &EnvConfig::default(), 12, 5, policy).expect("render");
            assert_eq!(frames.frames.len(), 13);
            assert_eq!(frames.rewards.len(), 12);
            assert!(frames.rewards.iter().all(|r| (0.0..=2.0).contains(r)));
            // The walker moves: not all frames are the same.
            assert!(frames.frames.windows(2).any(|w| w[0] != w[1]));
            let written = write_frames(&frames, dir.path()).expect("write");
            assert_eq!(written.frames.len(), 13);
            assert!(written.contact_sheet.is_file());
        }
    }
}
