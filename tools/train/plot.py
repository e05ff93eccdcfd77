"""Training curves from log.csv as a PNG (PIL only, no matplotlib).

    .venv-ref/bin/python tools/train/plot.py out/train/log.csv tools/train/curves.png
Four panels: total loss; the loss terms; the per-step SC IoU / mIoU on the sampled
voxels; the learning rate. Thin lines = per step, thick = moving average (window 25).
"""
from __future__ import annotations

import csv
import sys

from PIL import Image, ImageDraw

COLORS = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
          (140, 86, 75), (227, 119, 194)]


def smooth(v, w=25):
    out, s = [], 0.0
    for i, x in enumerate(v):
        s += x
        if i >= w:
            s -= v[i - w]
        out.append(s / min(i + 1, w))
    return out


def panel(d, box, title, xs, series, log_y=False, ymin=None, ymax=None):
    import math
    x0, y0, x1, y1 = box
    d.rectangle(box, outline=(0, 0, 0))
    d.text((x0 + 5, y0 - 14), title, fill=(0, 0, 0))
    tr = (lambda v: math.log10(max(v, 1e-12))) if log_y else (lambda v: v)
    allv = [tr(v) for _, ys in series for v in ys]
    lo = min(allv) if ymin is None else tr(ymin)
    hi = max(allv) if ymax is None else tr(ymax)
    if hi - lo < 1e-9:
        hi = lo + 1
    xmax = max(xs) if xs else 1
    def P(x, v):
        return (x0 + (x1 - x0) * x / xmax, y1 - (y1 - y0) * (tr(v) - lo) / (hi - lo))
    for k in range(5):
        v = lo + (hi - lo) * k / 4
        y = y1 - (y1 - y0) * k / 4
        d.line([(x0, y), (x0 + 4, y)], fill=(0, 0, 0))
        lab = f"{10 ** v:.2g}" if log_y else f"{v:.3g}"
        d.text((x0 - 45, y - 6), lab, fill=(0, 0, 0))
    for k in range(5):
        x = x0 + (x1 - x0) * k / 4
        d.text((x - 10, y1 + 4), f"{xmax * k / 4:.0f}", fill=(0, 0, 0))
    for i, (name, ys) in enumerate(series):
        c = COLORS[i % len(COLORS)]
        light = tuple(int(255 - (255 - ch) * 0.3) for ch in c)
        if len(ys) > 1:
            d.line([P(x, v) for x, v in zip(xs, ys)], fill=light, width=1)
            d.line([P(x, v) for x, v in zip(xs, smooth(ys))], fill=c, width=2)
        d.text((x1 - 110, y0 + 5 + 12 * i), name, fill=c)


def main():
    src, dst = sys.argv[1], sys.argv[2]
    rows = list(csv.DictReader(open(src)))
    # train.py's log.csv (step, sc_iou, miou), or the older one (iter, sc_iou_s, miou_s).
    key = lambda *names: next(n for n in names if rows and n in rows[0])
    xs = [int(r[key("step", "iter")]) for r in rows]
    f = lambda k: [float(r[k]) for r in rows]
    W, H = 1200, 800
    im = Image.new("RGB", (W, H), (255, 255, 255))
    d = ImageDraw.Draw(im)
    hours = float(rows[-1]["time_s"]) / 3600 if rows else 0
    d.text((10, 5), f"SPHERE small on synthetic SemanticKITTI: {len(rows)} iterations, "
                    f"{hours:.2f} h (x axis: iteration)", fill=(0, 0, 0))
    panel(d, (70, 40, 580, 360), "total loss", xs, [("loss", f("loss"))])
    panel(d, (670, 40, 1180, 360), "loss terms (log y)", xs,
          [(n, v) for n, v in [
              ("CE", f("ce")), ("Lovasz", f("lovasz")), ("SCAL sem", f("scal_sem")),
              ("SCAL geo", f("scal_geo")), ("align", f("align")),
              ("orth x 1e6", [v * 1e6 for v in f("orth")])]
           if any(v)], log_y=True)  # a term that is off (all zeros) has no log
    panel(d, (70, 440, 580, 760), "train SC IoU / mIoU (sampled voxels)", xs,
          [("SC IoU", f(key("sc_iou", "sc_iou_s"))), ("mIoU", f(key("miou", "miou_s")))],
          ymin=0.0)
    panel(d, (670, 440, 1180, 760), "learning rate", xs, [("lr", f("lr"))], ymin=0.0)
    im.save(dst, optimize=True)
    print(f"wrote {dst}")


if __name__ == "__main__":
    main()
