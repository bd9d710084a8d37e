"""Train the crack network (`cnn`, a small U-Net) on real crack images; export ONNX.

    nice -n 10 /path/to/torch-venv/bin/python -m overlays.cracks.train_cnn \\
        [--data DIR] [--out PATH] [--work DIR] [--steps N] [--threads N] [--export-only]

PyTorch is needed here only, never to run the model (onnxruntime does): install it
in a separate environment (``python3.11 -m venv torchenv; torchenv/bin/pip install
torch onnx onnxscript numpy opencv-python-headless scikit-image``) and run this from
the repository root.

Data and split as `overlays.cracks.train`: masonry_cracks, crackforest and uav75's
training images only (the held-out ones `bench/cracks.py` reports are never read);
the training images are split again by `train.is_tuning` into *fit* images (the
network learns on them) and *tuning* images, which only choose the checkpoint and the
hysteresis thresholds (best min + mean F1 over the three sets, `train.choose_thresholds`).

Training: random 80 × 80 crops (each set drawn equally often, half the crops centred
on a crack pixel), rescaled by 0.6–1.6, flipped and turned, with a random tone curve
(γ 0.6–1.6, contrast, brightness), blur, noise and JPEG; loss = weighted
cross-entropy (crack 4, uav75's planking label 3, elsewhere 1; no label within 2 px
of a crack) + soft Dice on the crack; AdamW, one-cycle learning rate (peak 3e-3),
batch 12, a fixed seed, `--steps` steps, one thread (``--threads``: on a loaded
machine one thread is 5–10× faster per step than two). Every 500 steps the tuning
images choose the thresholds and score the network; the best checkpoint is kept.
Checkpoints every 100 steps under ``--work``: an interrupted run resumes
(``--export-only`` exports the best checkpoint so far). The network goes to ONNX
with its thresholds in the metadata (``--out``, default the shipped `cnn.CNN_PATH`;
mind it). ``--joints`` and ``--distractor-crops`` add synthetic straight joints and
crops centred on uav75's planking label (`Augment`; tried, worse on the tuning
images). On the shared 2-core machine (load 20–45) 100 steps take 70–190 s.

The shipped `model/crack_unet.onnx` is step 1000 of a 2000-step run with the default
options (best on the tuning images at steps 500 and 1000; stopped there for time; its
first 600 steps ran under an earlier revision of this script whose crop sampler drew
its random numbers in another order), so rerunning gives a model of the same kind,
not the same bytes.
"""

from __future__ import annotations

import argparse
import json
import logging
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
from torch import nn

from overlays.cracks.cnn import (
    CNN_PATH,
    DOWNSAMPLE,
    N_INPUTS,
    UNET_CHANNELS,
    cnn_inputs,
)
from overlays.cracks.segment import mask_from_probability, to_gray01
from overlays.cracks.train import (
    TOL_PX,
    choose_thresholds,
    f1_tolerant,
    is_tuning,
    load_labels,
    real_sets,
    split,
)

logger = logging.getLogger(__name__)

CROP_PX = 80
BATCH = 12
MIN_LENGTH_PX = 20
W_CRACK, W_DISTRACTOR = 4.0, 3.0


@dataclass(frozen=True, kw_only=True)
class Augment:
    """Optional extra training crops (both off in the shipped model: with 0.25 / 0.2 the
    tuning images' F1 fell, uav75 0.70 → 0.43, see docs/cracks.md)."""

    joints: float = 0.0
    """Share of the crops given synthetic straight joints (`_add_joints`)."""
    distractor_crops: float = 0.0
    """Share of the crops centred on a distractor pixel (uav75's planking label)."""


def _conv(cin: int, cout: int, dilation: int = 1) -> list[nn.Module]:
    return [
        nn.Conv2d(cin, cout, 3, padding=dilation, dilation=dilation, bias=False),
        nn.BatchNorm2d(cout),
        nn.ReLU(inplace=True),
    ]


def _block(cin: int, cout: int, dilation: int = 1) -> nn.Sequential:
    return nn.Sequential(*_conv(cin, cout), *_conv(cout, cout, dilation))


class UNet(nn.Module):
    """Encoder–decoder, `UNET_CHANNELS` per level (each level half the resolution of
    the one before), skip connections, bilinear upsampling, a dilated bottleneck, one
    convolution at full resolution on the way up (the costly level);
    (B, 2, H, W) → (B, 1, H, W) logits, H and W multiples of `DOWNSAMPLE`."""

    def __init__(self, ch: tuple[int, ...] = UNET_CHANNELS) -> None:
        super().__init__()
        cin = (N_INPUTS, *ch[:-1])
        self.enc = nn.ModuleList(
            [
                _block(i, o, dilation=2 if k == len(ch) - 1 else 1)
                for k, (i, o) in enumerate(zip(cin, ch, strict=True))
            ]
        )
        # in the order they run: from the deepest level up
        self.dec = nn.ModuleList(
            [_block(ch[k + 1] + ch[k], ch[k]) for k in range(len(ch) - 2, 0, -1)]
            + [nn.Sequential(*_conv(ch[1] + ch[0], ch[0]))]
        )
        self.head = nn.Conv2d(ch[0], 1, 1)
        self.pool = nn.MaxPool2d(2)
        self.up = nn.Upsample(scale_factor=2, mode="bilinear", align_corners=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        skips = []
        for k, e in enumerate(self.enc):
            x = e(x if k == 0 else self.pool(x))
            skips.append(x)
        y = skips.pop()
        for d in self.dec:
            y = d(torch.cat([self.up(y), skips.pop()], 1))
        return self.head(y)


class _Image:
    def __init__(self, set_name: str, pair: tuple[Path, Path]) -> None:
        img, gt, dis = load_labels(pair)
        self.set_name = set_name
        self.name = f"{pair[0].parent.name}/{pair[0].name}"
        self.gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        self.gt = gt
        self.distractor = dis
        self.crack_px = np.argwhere(gt)
        self.distractor_px = np.argwhere(dis)


def _weights(gt: np.ndarray, dis: np.ndarray) -> np.ndarray:
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * TOL_PX + 1, 2 * TOL_PX + 1))
    band = (cv2.dilate(gt.astype(np.uint8), k) > 0) & ~gt
    w = np.ones(gt.shape, np.float32)
    w[dis] = W_DISTRACTOR
    w[band] = 0.0
    w[gt] = W_CRACK
    return w


def _add_joints(
    g: np.ndarray, dis: np.ndarray, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Paint 1–3 parallel straight dark lines across the crop (formwork or mortar
    joints: ruler-straight, as long as the wall, often periodic), labelled distractor."""
    out = g.shape[0]
    n = int(rng.integers(1, 4))
    axis = rng.random() < 0.6
    ang = rng.choice([0.0, np.pi / 2]) + rng.normal(0, 0.03) if axis else rng.uniform(0, np.pi)
    d = np.array([np.cos(ang), np.sin(ang)])
    nrm = np.array([-d[1], d[0]])
    spacing = rng.uniform(15, 60)
    off0 = rng.uniform(-out / 2, out / 2)
    canvas: np.ndarray = np.zeros_like(g, dtype=np.float32)
    c = np.array([out / 2, out / 2])
    width = int(rng.integers(1, 4))
    for i in range(n):
        q = c + nrm * (off0 + i * spacing)
        a, b = (q - 2 * out * d).round().astype(int), (q + 2 * out * d).round().astype(int)
        cv2.line(canvas, (int(a[0]), int(a[1])), (int(b[0]), int(b[1])), 1.0, width, cv2.LINE_AA)
    canvas = cv2.GaussianBlur(canvas, (0, 0), float(rng.uniform(0.3, 1.0)))
    depth = float(rng.uniform(0.15, 0.5))
    g = g * (1.0 - depth * canvas)
    return g.astype(np.float32), dis | (canvas > 0.3)


def _crop(
    im: _Image, rng: np.random.Generator, aug: Augment
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(2, C, C) input, (C, C) crack target, (C, C) weight of one augmented crop."""
    s = float(np.exp(rng.uniform(np.log(0.6), np.log(1.6))))
    margin = 16
    out = CROP_PX + 2 * margin
    src = min(int(round(out / s)), *im.gray.shape)
    h, w = im.gray.shape
    u = rng.random()
    on_dis = 0.5 + aug.distractor_crops
    centre = im.crack_px if u < 0.5 else im.distractor_px if u < on_dis else im.crack_px[:0]
    if len(centre):
        cy, cx = centre[rng.integers(len(centre))]
        y0 = int(np.clip(cy - src // 2 + rng.integers(-src // 4, src // 4 + 1), 0, h - src))
        x0 = int(np.clip(cx - src // 2 + rng.integers(-src // 4, src // 4 + 1), 0, w - src))
    else:
        y0, x0 = int(rng.integers(0, h - src + 1)), int(rng.integers(0, w - src + 1))
    g: np.ndarray = im.gray[y0 : y0 + src, x0 : x0 + src].astype(np.float32) / 255.0
    gt_f = im.gt[y0 : y0 + src, x0 : x0 + src].astype(np.float32)
    dis_f = im.distractor[y0 : y0 + src, x0 : x0 + src].astype(np.float32)
    interp = cv2.INTER_AREA if src > out else cv2.INTER_LINEAR
    g = cv2.resize(g, (out, out), interpolation=interp)
    gt: np.ndarray = cv2.resize(gt_f, (out, out), interpolation=cv2.INTER_LINEAR) > 0.35
    dis: np.ndarray = cv2.resize(dis_f, (out, out), interpolation=cv2.INTER_NEAREST) > 0.5
    k = int(rng.integers(4))
    flip = bool(rng.random() < 0.5)
    g, gt, dis = (np.rot90(a, k) for a in (g, gt, dis))
    if flip:
        g, gt, dis = g[:, ::-1], gt[:, ::-1], dis[:, ::-1]
    g = np.ascontiguousarray(g)
    if rng.random() < aug.joints:
        g, dis = _add_joints(g, dis, rng)
    # tone curve, blur, noise, JPEG
    g = np.clip(g, 0, 1) ** float(np.exp(rng.uniform(np.log(0.6), np.log(1.6))))
    g = np.clip((g - 0.5) * rng.uniform(0.6, 1.4) + 0.5 + rng.uniform(-0.15, 0.15), 0, 1)
    if rng.random() < 0.3:
        g = cv2.GaussianBlur(g, (0, 0), float(rng.uniform(0.4, 1.2)))
    if rng.random() < 0.5:
        g = g + rng.normal(0.0, rng.uniform(0.005, 0.03), g.shape).astype(np.float32)
    g8 = np.clip(g * 255 + 0.5, 0, 255).astype(np.uint8)
    if rng.random() < 0.3:
        ok, buf = cv2.imencode(".jpg", g8, [cv2.IMWRITE_JPEG_QUALITY, int(rng.integers(40, 95))])
        g8 = cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE)
    x = cnn_inputs(to_gray01(g8))[:, margin:-margin, margin:-margin]
    gt = np.ascontiguousarray(gt[margin:-margin, margin:-margin])
    dis = np.ascontiguousarray(dis[margin:-margin, margin:-margin])
    return x, gt.astype(np.float32), _weights(gt, dis & ~gt)


def _batch(
    images: dict[str, list[_Image]], rng: np.random.Generator, aug: Augment
) -> tuple[torch.Tensor, ...]:
    names = list(images)
    xs, ys, ws = [], [], []
    for _ in range(BATCH):
        ims = images[names[int(rng.integers(len(names)))]]
        x, y, w = _crop(ims[int(rng.integers(len(ims)))], rng, aug)
        xs.append(x)
        ys.append(y)
        ws.append(w)
    return (
        torch.from_numpy(np.stack(xs)),
        torch.from_numpy(np.stack(ys)[:, None]),
        torch.from_numpy(np.stack(ws)[:, None]),
    )


def _loss(logit: torch.Tensor, y: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    bce = nn.functional.binary_cross_entropy_with_logits(logit, y, weight=w, reduction="sum")
    bce = bce / w.sum().clamp(min=1.0)
    p = torch.sigmoid(logit) * (w > 0)
    inter = (p * y).sum((1, 2, 3))
    dice = 1 - (2 * inter + 1) / (p.sum((1, 2, 3)) + y.sum((1, 2, 3)) + 1)
    return bce + 0.5 * dice.mean()


@torch.no_grad()
def predict(net: UNet, gray8: np.ndarray) -> np.ndarray:
    """(H, W) probability of a whole grey image (training-time check; the shipped
    model runs through `cnn.probability`)."""
    net.eval()
    x = cnn_inputs(to_gray01(gray8))
    _, h, w = x.shape
    ph, pw = -h % DOWNSAMPLE, -w % DOWNSAMPLE
    x = np.pad(x, ((0, 0), (0, ph), (0, pw)), mode="reflect")
    out = torch.sigmoid(net(torch.from_numpy(x)[None]))[0, 0, :h, :w].numpy()
    return np.asarray(out, np.float32)


def _tuning_f1(net: UNet, tune: dict[str, list[_Image]]) -> tuple[float, float, dict[str, float]]:
    probs = {n: [predict(net, im.gray) for im in ims] for n, ims in tune.items()}
    gts = {n: [im.gt for im in ims] for n, ims in tune.items()}
    high, low = choose_thresholds(probs, gts, MIN_LENGTH_PX)
    fs = {
        n: f1_tolerant(
            [mask_from_probability(p, high, low, MIN_LENGTH_PX) for p in probs[n]], gts[n]
        )[2]
        for n in probs
    }
    return high, low, fs


def export_onnx(net: UNet, out: Path, high: float, low: float) -> None:
    """The network as ONNX (dynamic height and width), the thresholds in its metadata."""
    import onnx

    net.eval()
    tmp = out.with_suffix(".tmp.onnx")
    out.parent.mkdir(parents=True, exist_ok=True)
    torch.onnx.export(
        net, (torch.zeros(1, 2, 64, 64),), str(tmp), input_names=["x"], output_names=["logit"],
        dynamic_axes={"x": {2: "h", 3: "w"}, "logit": {2: "h", 3: "w"}}, opset_version=17,
        dynamo=False,
    )  # fmt: skip
    m = onnx.load(str(tmp))
    m.metadata_props.add(key="thresholds", value=json.dumps({"high": high, "low": low}))
    onnx.save(m, str(tmp))
    tmp.replace(out)


def train(
    data: Path | None = None,
    out: Path = CNN_PATH,
    *,
    work: Path = Path("bench/work/train_cnn"),
    steps: int = 2000,
    seed: int = 0,
    threads: int = 1,
    channels: tuple[int, ...] = UNET_CHANNELS,
    aug: Augment | None = None,
    export_only: bool = False,
) -> Path:
    """Train (or resume) for `steps` steps, keep the checkpoint best on the tuning
    images, export it to `out`; `export_only`: export the best checkpoint so far."""
    aug = aug or Augment()
    torch.set_num_threads(threads)
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    sets = real_sets(data)
    if not sets:
        raise SystemExit("no training data (see --data)")
    fit: dict[str, list[_Image]] = {}
    tune: dict[str, list[_Image]] = {}
    for name, pairs in sets.items():
        tr = split(pairs, training=True)
        fit[name] = [_Image(name, p) for p in tr if not is_tuning(p[0].name)]
        tune[name] = [_Image(name, p) for p in tr if is_tuning(p[0].name)]
        logger.info("%s: %d fit, %d tuning images", name, len(fit[name]), len(tune[name]))
    net = UNet(channels).to(memory_format=torch.channels_last)
    logger.info("%d parameters", sum(p.numel() for p in net.parameters()))
    opt = torch.optim.AdamW(net.parameters(), lr=3e-3, weight_decay=1e-4)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=3e-3, total_steps=steps, pct_start=0.05)
    work.mkdir(parents=True, exist_ok=True)
    ckpt = work / "checkpoint.pt"
    step, best = 0, None
    if ckpt.is_file():
        st = torch.load(ckpt, weights_only=False)
        net.load_state_dict(st["net"])
        opt.load_state_dict(st["opt"])
        sched.load_state_dict(st["sched"])
        rng.bit_generator.state = st["rng"]
        step, best = st["step"], st.get("best")
        logger.info("resumed at step %d", step)
    t0 = time.perf_counter()
    run_loss = 0.0
    while step < steps and not export_only:
        net.train()
        x, y, w = _batch(fit, rng, aug)
        loss = _loss(net(x.to(memory_format=torch.channels_last)), y, w)
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        step += 1
        run_loss += float(loss.detach())
        if step % 100 == 0 or step == steps:
            msg = f"step {step}: loss {run_loss / 100:.4f} ({time.perf_counter() - t0:.0f} s)"
            run_loss = 0.0
            if step % 500 == 0 or step == steps:  # tuning images: keep the best
                high, low, fs = _tuning_f1(net, tune)
                score = min(fs.values()) + float(np.mean(list(fs.values())))
                msg += f"; tuning F1 { ({n: round(f, 3) for n, f in fs.items()}) } at {high}/{low}"
                if best is None or score > best["score"]:
                    best = {"score": score, "step": step, "high": high, "low": low, "f1": fs}
                    torch.save(net.state_dict(), work / "best.pt")
            logger.info(msg)
            st = {"net": net.state_dict(), "opt": opt.state_dict(), "sched": sched.state_dict(),
                  "rng": rng.bit_generator.state, "step": step, "best": best}  # fmt: skip
            torch.save(st, work / "checkpoint.tmp.pt")
            (work / "checkpoint.tmp.pt").replace(ckpt)
    if best is None:
        raise SystemExit(f"no checkpoint chosen on the tuning images yet under {work}")
    net.load_state_dict(torch.load(work / "best.pt"))
    export_onnx(net, out, best["high"], best["low"])
    logger.info("kept step %d (tuning F1 %s at %s/%s); saved %s", best["step"], best["f1"],
                best["high"], best["low"], out)  # fmt: skip
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, default=None, help="shared data folder")
    ap.add_argument("--out", type=Path, default=CNN_PATH, help="model file (.onnx)")
    ap.add_argument("--work", type=Path, default=Path("bench/work/train_cnn"),
                    help="checkpoints (a run resumes from them)")  # fmt: skip
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--channels", default=",".join(map(str, UNET_CHANNELS)),
                    help="channels per level, comma-separated")  # fmt: skip
    ap.add_argument(
        "--joints", type=float, default=0.0, help="share of crops with synthetic joints"
    )
    ap.add_argument("--distractor-crops", type=float, default=0.0,
                    help="share of crops centred on the distractor label")  # fmt: skip
    ap.add_argument("--export-only", action="store_true",
                    help="export the best checkpoint so far, train no further")  # fmt: skip
    a = ap.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    train(a.data, a.out, work=a.work, steps=a.steps, threads=a.threads,
          channels=tuple(int(c) for c in a.channels.split(",")), aug=Augment(joints=a.joints, distractor_crops=a.distractor_crops), export_only=a.export_only)  # fmt: skip


if __name__ == "__main__":
    main()
