#!/usr/bin/env python3
"""Time one training step of a PyTorch peer of lodac, for ``cargo xtask bench``.

    .venv-torch/bin/python bench/peer/steps.py SPEC [--reps R] [--warmup W]

SPEC is a JSON file ``{"step": NAME, "preset": ..., "config": {...}, ...}`` (``make_spec.py`` writes
one from ``lodac config show``); ``config`` is the resolved TOML section the step reads, with lodac's key
names. Steps and the extra keys they need:

- ``world-model`` ([world_model]; ``action_dim``) -> ``world_model.py``
- ``lodac``, ``lodac-neutral`` ([lodac]; ``feat_dim``, ``action_dim``) -> ``lodac_agent.py``
- ``lompo`` ([lompo]; ``feat_dim``, ``action_dim``) -> ``lompo_agent.py``
- ``combo`` ([combo]; ``feat_dim``, ``action_dim``) -> ``combo_agent.py``
- ``lodac-o`` ([lodac_o]; ``feat_dim``, ``action_dim``) -> ``lodac_o_agent.py``
- ``sac`` ([sac]; ``obs_dim``, ``action_dim``, optional ``buffer_size``) -> ``sac_agent.py``

Optional for ``lodac*`` and ``lodac-o``: ``"critic_impl": "codac"`` times CODAC's two separate
``QuantileMlp`` critics instead of lodac's batched twin (the same function).

Runs W untimed then R timed steps on the CPU with ``torch.set_num_threads(2)`` (and
``OMP_WAIT_POLICY=PASSIVE`` unless the environment sets it), seeded with 0, and prints as its last
stdout line ``{"median_ms": ..., "ms": [...], "torch": "...", "threads": 2}``. Notes go to stderr.
Exit status 2 for a bad SPEC (unknown step, missing key), with the reason on stderr.
"""

import argparse
import importlib
import json
import os
import statistics
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

STEPS = {
    "world-model": "world_model",
    "lodac": "lodac_agent",
    "lodac-neutral": "lodac_agent",
    "lompo": "lompo_agent",
    "combo": "combo_agent",
    "lodac-o": "lodac_o_agent",
    "sac": "sac_agent",
}


def fail(message):
    print(f"steps.py: {message}", file=sys.stderr)
    sys.exit(2)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("spec", metavar="SPEC", help="JSON file: step, preset, config and dimensions")
    ap.add_argument("--reps", type=int, default=5, help="timed steps (default 5)")
    ap.add_argument("--warmup", type=int, default=1, help="untimed steps first (default 1)")
    args = ap.parse_args()
    if args.reps < 1 or args.warmup < 0:
        fail(f"--reps {args.reps} must be >= 1 and --warmup {args.warmup} >= 0")
    try:
        with open(args.spec) as fh:
            spec = json.load(fh)
    except (OSError, ValueError) as e:
        fail(f"cannot read SPEC {args.spec}: {e}")
    if not isinstance(spec, dict):
        fail(f"SPEC {args.spec} is not a JSON object")
    name = spec.get("step")
    if name not in STEPS:
        fail(f"unknown step {name!r} in {args.spec}; known: {', '.join(STEPS)}")

    # libgomp's default spin-wait (OMP_WAIT_POLICY unset) makes 2 threads 10-15x slower as soon as another
    # process wants the cores (SAC at the cpu shapes: 1.1 s against 66 ms passive, on the 2-core machine
    # beside two training runs); lodac's rayon workers go to sleep when idle. An explicit setting wins.
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    import numpy as np
    import torch

    torch.set_num_threads(2)
    torch.manual_seed(0)
    np.random.seed(0)
    import common

    module = importlib.import_module(STEPS[name])
    try:
        step = module.make_step(spec)
    except common.SpecError as e:
        fail(f"{args.spec}: {e}")
    except (TypeError, ValueError) as e:
        fail(f"{args.spec}: a config value of the wrong type or shape: {e}")
    try:
        ms = common.time_steps(step, args.reps, args.warmup)
    except common.SpecError as e:
        fail(f"{args.spec}: {e}")
    print(f"{name} ({spec.get('preset', '?')}): median {statistics.median(ms):.1f} ms over {len(ms)} steps "
          f"after {args.warmup} warm-up (OMP_WAIT_POLICY={os.environ['OMP_WAIT_POLICY']})", file=sys.stderr)
    print(json.dumps({"median_ms": statistics.median(ms), "ms": ms, "torch": torch.__version__,
                      "threads": torch.get_num_threads()}))


if __name__ == "__main__":
    main()
