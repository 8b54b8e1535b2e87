#!/usr/bin/env python3
"""Write a ``steps.py`` SPEC from lodac's resolved configuration.

    python3 bench/peer/make_spec.py PRESET STEP [-o FILE] [--bin LODAC] [--config F]... [--set K=V]...
                                    [--toml FILE] [--action-dim 6] [--obs-dim 24] [--critic-impl codac]

Runs ``LODAC config show --preset PRESET`` (with any ``--config`` / ``--set`` passed on), or reads that
output from ``--toml FILE`` (``-`` for stdin), takes the section STEP trains with and prints (or writes
to ``-o``) the SPEC JSON. ``feat_dim`` is ``world_model.deter + world_model.stoch`` of the same
configuration; ``action_dim`` defaults to 6 (walker_walk, whatever ``env.task`` the preset names:
the presets' default task is point_mass_risky, |A| = 2) and ``obs_dim`` (SAC) to 24 (walker's
proprioceptive state). ``lodac-neutral`` is the ``[lodac]`` section with ``risk = {kind = "neutral"}``.
The lodac binary: ``--bin``, else ``$LODAC_BIN``, else ``target/release/lodac`` if built, else ``lodac``
on the PATH. Needs Python >= 3.11 (``tomllib``).
"""

import argparse
import json
import os
import shutil
import subprocess
import sys
import tomllib

SECTIONS = {
    "world-model": "world_model",
    "lodac": "lodac",
    "lodac-neutral": "lodac",
    "lompo": "lompo",
    "combo": "combo",
    "lodac-o": "lodac_o",
    "sac": "sac",
}
ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def lodac_binary(arg):
    if arg:
        return arg
    if os.environ.get("LODAC_BIN"):
        return os.environ["LODAC_BIN"]
    built = os.path.join(ROOT, "target", "release", "lodac")
    if os.path.exists(built):
        return built
    found = shutil.which("lodac")
    if found:
        return found
    sys.exit("make_spec.py: no lodac binary: pass --bin, set LODAC_BIN, or build target/release/lodac")


def resolved_toml(args):
    if args.toml:
        text = sys.stdin.read() if args.toml == "-" else open(args.toml).read()
    else:
        cmd = [lodac_binary(args.bin), "config", "show", "--preset", args.preset, "--quiet"]
        for f in args.config:
            cmd += ["--config", f]
        for kv in args.set:
            cmd += ["--set", kv]
        r = subprocess.run(cmd, capture_output=True, text=True)
        if r.returncode != 0:
            sys.exit(f"make_spec.py: {' '.join(cmd)} failed ({r.returncode}):\n{r.stderr}")
        text = r.stdout
    return tomllib.loads(text)


def make_spec(cfg, preset, step, action_dim=6, obs_dim=24, critic_impl=None):
    """The SPEC dict for ``step`` from a resolved configuration ``cfg`` (a dict of TOML sections)."""
    if step not in SECTIONS:
        raise KeyError(f"unknown step {step!r}; known: {', '.join(SECTIONS)}")
    section = SECTIONS[step]
    if section not in cfg:
        raise KeyError(f"the configuration has no [{section}] section")
    spec = {"step": step, "preset": preset, "config": dict(cfg[section])}
    if step == "sac":
        spec["obs_dim"] = obs_dim
    elif step != "world-model":
        wm = cfg.get("world_model", {})
        if "deter" not in wm or "stoch" not in wm:
            raise KeyError("the configuration's [world_model] has no deter / stoch (needed for feat_dim)")
        spec["feat_dim"] = wm["deter"] + wm["stoch"]
    spec["action_dim"] = action_dim
    if step == "lodac-neutral":
        spec["config"]["risk"] = {"kind": "neutral"}
    if critic_impl and step in ("lodac", "lodac-neutral", "lodac-o"):
        spec["critic_impl"] = critic_impl
    return spec


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("preset", help="debug, quick, cpu or paper")
    ap.add_argument("step", choices=sorted(SECTIONS))
    ap.add_argument("-o", "--output", help="write the SPEC here (default: stdout)")
    ap.add_argument("--bin", help="the lodac binary")
    ap.add_argument("--config", action="append", default=[], help="passed on to lodac config show")
    ap.add_argument("--set", action="append", default=[], help="passed on to lodac config show")
    ap.add_argument("--toml", help="read the resolved TOML from this file ('-': stdin) instead of running lodac")
    ap.add_argument("--action-dim", type=int, default=6, help="action dimension (default 6, walker_walk)")
    ap.add_argument("--obs-dim", type=int, default=24, help="SAC's state dimension (default 24, walker)")
    ap.add_argument("--critic-impl", choices=["twin", "codac"], help="IQN critic of the lodac / lodac-o peers")
    args = ap.parse_args()
    cfg = resolved_toml(args)
    try:
        spec = make_spec(cfg, args.preset, args.step, args.action_dim, args.obs_dim, args.critic_impl)
    except KeyError as e:
        sys.exit(f"make_spec.py: {e.args[0]}")
    text = json.dumps(spec, indent=2) + "\n"
    if args.output:
        with open(args.output, "w") as fh:
            fh.write(text)
    else:
        sys.stdout.write(text)


if __name__ == "__main__":
    main()
