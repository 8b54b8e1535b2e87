#!/usr/bin/env python3
"""Step-by-step parity of lodac's `walker_walk` against dm_control's walker-walk.

For each seed: reset dm_control's `suite.load('walker', 'walk')`, save the physics state (`qpos`, `qvel`) to
STATE.npz and a uniform random action sequence (float32, fixed by the seed) to ACTIONS.npy; step dm_control
with it (each action held for `--action-repeat` control steps, rewards summed, as lodac's ActionRepeat);
run `lodac env replay walker_walk --init STATE.npz --actions ACTIONS.npy --out OUT.npz`; compare joint
positions, velocities and rewards step by step, and the 64x64 pixels (camera 0, as DMC renders walker)
by mean absolute difference when dm_control can render headless (MUJOCO_GL=egl by default; the pixel
comparison is skipped, and the output says so, when it cannot).

Usage (from the repository root):
    cargo xtask parity                      # creates .venv-parity, builds lodac --features mujoco, runs this
or by hand:
    python3 -m venv .venv-parity && .venv-parity/bin/pip install -r scripts/parity/requirements.txt
    cargo xtask setup-mujoco && cargo build --features mujoco --bin lodac
    .venv-parity/bin/python scripts/parity/walker_parity.py --lodac target/debug/lodac

Exit status 1 if any seed's positions, velocities or rewards differ by more than --tol within the first
--check-steps agent steps.
"""

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
from dm_control import suite  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]


def dmc_rollout(seed, actions, action_repeat, frame_stride, render):
    env = suite.load("walker", "walk", task_kwargs={"random": seed})
    env.reset()
    physics = env.physics
    init = {"qpos": physics.data.qpos.copy(), "qvel": physics.data.qvel.copy()}
    qpos, qvel, rewards, frames = [init["qpos"]], [init["qvel"]], [], []
    render_error = None

    def grab():
        nonlocal render_error
        if render and render_error is None:
            try:
                frames.append(physics.render(64, 64, camera_id=0))
            except Exception as e:  # no headless OpenGL here
                render_error = f"{type(e).__name__}: {e}"

    if frame_stride > 0:
        grab()
    for t, a in enumerate(actions):
        r = 0.0
        for _ in range(action_repeat):
            ts = env.step(a.astype(np.float64))
            r += ts.reward
        rewards.append(r)
        qpos.append(physics.data.qpos.copy())
        qvel.append(physics.data.qvel.copy())
        if frame_stride > 0 and (t + 1) % frame_stride == 0:
            grab()
    return init, np.array(qpos), np.array(qvel), np.array(rewards), frames, render_error


def first_exceeding(diff, tol):
    idx = np.nonzero(diff > tol)[0]
    return int(idx[0]) if len(idx) else None


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--lodac", default=str(ROOT / "target/debug/lodac"))
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    p.add_argument("--steps", type=int, default=200, help="agent steps per seed")
    p.add_argument("--action-repeat", type=int, default=2)
    p.add_argument("--frame-stride", type=int, default=10)
    p.add_argument("--check-steps", type=int, default=50)
    p.add_argument("--tol", type=float, default=1e-6)
    p.add_argument("--out-dir", default=str(ROOT / "runs/parity"))
    p.add_argument("--no-render", action="store_true", help="skip the pixel comparison")
    args = p.parse_args()

    out_dir = Path(args.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ)
    # In case the binary has no rpath to the library (cargo xtask setup-mujoco puts it there).
    lib = str(ROOT / "third_party/mujoco/lib")
    env["LD_LIBRARY_PATH"] = lib + (":" + env["LD_LIBRARY_PATH"] if env.get("LD_LIBRARY_PATH") else "")

    summary, ok = [], True
    for seed in args.seeds:
        actions = np.random.RandomState(10_000 + seed).uniform(-1, 1, (args.steps, 6)).astype(np.float32)
        init, qpos, qvel, rew, frames, render_error = dmc_rollout(
            seed, actions, args.action_repeat, args.frame_stride, not args.no_render
        )
        state_path = out_dir / f"seed{seed}_state.npz"
        actions_path = out_dir / f"seed{seed}_actions.npy"
        ours_path = out_dir / f"seed{seed}_lodac.npz"
        np.savez(state_path, **init)
        np.save(actions_path, actions)
        cmd = [
            args.lodac, "env", "replay", "walker_walk", "--init", str(state_path), "--actions",
            str(actions_path), "--out", str(ours_path), "--frame-stride", str(args.frame_stride),
            "--action-repeat", str(args.action_repeat),
        ]
        subprocess.run(cmd, check=True, env=env, stdout=subprocess.DEVNULL)
        ours = np.load(ours_path)
        n = min(len(rew), len(ours["reward"]))
        dq = np.abs(ours["qpos"][: n + 1] - qpos[: n + 1]).max(axis=1)[1:]
        dv = np.abs(ours["qvel"][: n + 1] - qvel[: n + 1]).max(axis=1)[1:]
        dr = np.abs(ours["reward"][:n].astype(np.float64) - rew[:n])
        k = min(args.check_steps, n)
        row = {
            "seed": seed,
            "steps": n,
            "init_qpos": [round(float(x), 6) for x in init["qpos"]],
            f"max_qpos_diff_first_{k}": float(dq[:k].max()),
            f"max_qvel_diff_first_{k}": float(dv[:k].max()),
            f"max_reward_diff_first_{k}": float(dr[:k].max()),
            "max_qpos_diff_all": float(dq.max()),
            "max_qvel_diff_all": float(dv.max()),
            "max_reward_diff_all": float(dr.max()),
            "first_step_qpos_diff_over_tol": first_exceeding(dq, args.tol),
            "first_step_reward_diff_over_tol": first_exceeding(dr, args.tol),
            "return_dmc": float(rew[:n].sum()),
            "return_lodac": float(ours["reward"][:n].sum()),
        }
        if args.no_render:
            row["pixels"] = "skipped (--no-render)"
        elif render_error is not None:
            row["pixels"] = f"skipped: dm_control cannot render here ({render_error})"
        else:
            dmc_frames = np.array(frames[: len(ours["pixels"])], dtype=np.float64)
            ours_frames = ours["pixels"][: len(dmc_frames)].astype(np.float64)
            mad = np.abs(dmc_frames - ours_frames).mean(axis=(1, 2, 3))
            row["pixels_mean_abs_diff"] = float(mad.mean())
            row["pixels_mean_abs_diff_per_frame"] = [round(float(m), 2) for m in mad]
            np.save(out_dir / f"seed{seed}_dmc_pixels.npy", np.array(frames, dtype=np.uint8))
        if max(dq[:k].max(), dv[:k].max(), dr[:k].max()) > args.tol:
            ok = False
        summary.append(row)
        print(json.dumps(row))
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=1))
    print(f"parity {'OK' if ok else 'FAILED'}: tolerance {args.tol} over the first {args.check_steps} agent "
          f"steps (action repeat {args.action_repeat}); summary in {out_dir / 'summary.json'}")
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
