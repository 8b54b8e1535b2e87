"""Read a TensorBoard event file with TensorBoard's own EventAccumulator and print it as JSON.

Used by tensorboard_readback.rs to check that lodac's hand-written event files are read by the real
reader. Usage: read_events.py <event file or folder>. Output (stdout, one JSON object):

    {"file_version": ..., "tags": {...},
     "scalars": {tag: [[step, value], ...]},
     "images": {tag: [{"step", "width", "height", "png_width", "png_height", "png_bytes"}]},
     "histograms": {tag: [{"step", "min", "max", "num", "sum", "sum_squares", "bucket_limit", "bucket"}]},
     "texts": {tag: [{"step", "text", "plugin"}]}}

JSON has no NaN/inf, so non-finite floats are printed as the strings "NaN", "Infinity", "-Infinity".
"""

import json
import math
import struct
import sys

from tensorboard.backend.event_processing import event_accumulator as ea


def num(x):
    x = float(x)
    if math.isnan(x):
        return "NaN"
    if math.isinf(x):
        return "Infinity" if x > 0 else "-Infinity"
    return x


def main():
    acc = ea.EventAccumulator(sys.argv[1], size_guidance={k: 0 for k in ea.STORE_EVERYTHING_SIZE_GUIDANCE})
    acc.Reload()
    tags = acc.Tags()
    out = {"file_version": acc.file_version, "tags": {k: v for k, v in tags.items() if isinstance(v, list)}}
    out["scalars"] = {t: [[e.step, num(e.value)] for e in acc.Scalars(t)] for t in tags[ea.SCALARS]}
    images = {}
    for t in tags[ea.IMAGES]:
        rows = []
        for e in acc.Images(t):
            png = e.encoded_image_string
            assert png[:8] == b"\x89PNG\r\n\x1a\n", "not a PNG"
            w, h = struct.unpack(">II", png[16:24])  # IHDR width, height
            rows.append({"step": e.step, "width": e.width, "height": e.height,
                         "png_width": w, "png_height": h, "png_bytes": len(png)})
        images[t] = rows
    out["images"] = images
    out["histograms"] = {
        t: [{"step": e.step, "min": num(e.histogram_value.min), "max": num(e.histogram_value.max),
             "num": num(e.histogram_value.num), "sum": num(e.histogram_value.sum),
             "sum_squares": num(e.histogram_value.sum_squares),
             "bucket_limit": [num(x) for x in e.histogram_value.bucket_limit],
             "bucket": [num(x) for x in e.histogram_value.bucket]}
            for e in acc.Histograms(t)]
        for t in tags[ea.HISTOGRAMS]
    }
    texts = {}
    for t in tags[ea.TENSORS]:
        plugin = acc.SummaryMetadata(t).plugin_data.plugin_name
        rows = []
        for e in acc.Tensors(t):
            tp = e.tensor_proto
            assert tp.dtype == 7, f"dtype {tp.dtype} is not DT_STRING"
            assert [d.size for d in tp.tensor_shape.dim] == [1], tp.tensor_shape
            rows.append({"step": e.step, "text": tp.string_val[0].decode("utf-8"), "plugin": plugin})
        texts[t] = rows
    out["texts"] = texts
    json.dump(out, sys.stdout, allow_nan=False)


if __name__ == "__main__":
    main()
