#!/usr/bin/env python3
"""Check a lodac-nn checkpoint with Python's own safetensors reader.

Usage: read_checkpoint.py CHECKPOINT EXPECTED_JSON

EXPECTED_JSON holds {"tensors": {name: {"shape": [..], "data": [..]}}, "metadata": {key: value}}.
Loads CHECKPOINT with safetensors.numpy.load_file and safe_open(...).metadata(), compares names,
shapes, dtypes and values, and exits non-zero with a message on any difference. Prints a JSON summary.
"""

import json
import sys

import numpy as np
from safetensors import safe_open
from safetensors.numpy import load_file


def main():
    path, expected_path = sys.argv[1], sys.argv[2]
    with open(expected_path) as f:
        expected = json.load(f)
    tensors = load_file(path)
    with safe_open(path, framework="numpy") as f:
        metadata = f.metadata()

    errors = []
    want = expected["tensors"]
    if sorted(tensors) != sorted(want):
        errors.append(f"names differ: file {sorted(tensors)}, expected {sorted(want)}")
    for name, spec in want.items():
        if name not in tensors:
            continue
        t = tensors[name]
        if t.dtype != np.float32:
            errors.append(f"{name}: dtype {t.dtype}, expected float32")
        if list(t.shape) != spec["shape"]:
            errors.append(f"{name}: shape {list(t.shape)}, expected {spec['shape']}")
            continue
        ref = np.asarray(spec["data"], dtype=np.float32).reshape(spec["shape"])
        if not np.array_equal(t, ref):
            errors.append(f"{name}: values differ, max diff {np.abs(t - ref).max()}")
    for key, value in expected["metadata"].items():
        if metadata.get(key) != value:
            errors.append(f"metadata {key}: {metadata.get(key)!r}, expected {value!r}")
    config = json.loads(metadata["config"])

    if errors:
        print("\n".join(errors), file=sys.stderr)
        sys.exit(1)
    print(
        json.dumps(
            {
                "names": sorted(tensors),
                "shapes": {k: list(v.shape) for k, v in tensors.items()},
                "metadata": metadata,
                "config": config,
            }
        )
    )


if __name__ == "__main__":
    main()
