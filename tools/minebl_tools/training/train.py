"""Train BallNet on simulated frames and export it to ONNX: ``python -m minebl_tools.training.train``.

Steps: render the training split (``minebl_ros.sim.dataset``, scenes 0..scenes-1; the last
``val_scenes`` of them only choose the score threshold), add one small-target-reorganized copy
of every frame (``augment.reorganize``, unless --no-reorganize: the ablation), then train on
random crops with the per-crop augmentation (``augment.random_crop``, ``augment.photometric``)
with the CenterNet focal loss on the heatmap and L1 on offset and log radius, export ONNX
(uint8 input, score threshold in its metadata) and write ``<out>.json`` with the settings and
validation figures. PyTorch is a training-only extra (requirements-train.txt).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from minebl_ros.core.errors import MineblError
from minebl_ros.sim.dataset import Sample, render_scene
from minebl_tools.training import augment
from minebl_tools.training.model import BallNet
from minebl_tools.training.targets import STRIDE, make_targets

CROP_HW = (224, 320)


class TrainError(MineblError, ValueError):
    """Bad training settings."""


@dataclass(frozen=True)
class TrainConfig:
    """Everything that determines the shipped model (recorded in the model card)."""

    scenes: int = 560
    val_scenes: int = 40
    frames_per_scene: int = 2
    iterations: int = 14000
    batch: int = 16
    lr: float = 3e-3
    width: int = 24
    negative_weight: float = 4.0  # background loss weight at bright non-ball spots of a crop (hard negatives)
    seed: int = 7
    reorganize: bool = True
    histogram_matching: bool = True
    adjacent: float = 0.0  # share of the pasted balls set against a bright spot or a ball (augment.PasteParams)
    threads: int = 1
    workers: int = 1


def _render(args: tuple[int, int]) -> list[Sample]:
    return render_scene("train", args[0], args[1])


def render_cached(cfg: TrainConfig, cache: Path) -> list[list[Sample]]:
    """Samples per scene, rendered once into cache (npz per scene) and read back afterwards."""
    cache.mkdir(parents=True, exist_ok=True)
    todo = [i for i in range(cfg.scenes) if not (cache / f"scene_{i:05d}_{cfg.frames_per_scene}.npz").exists()]
    if todo:
        t0 = time.time()
        with ProcessPoolExecutor(max_workers=cfg.workers) as ex:
            for i, samples in zip(todo, ex.map(_render, [(i, cfg.frames_per_scene) for i in todo]), strict=True):
                arrays = {}
                for k, s in enumerate(samples):
                    arrays[f"grey{k}"] = s.grey
                    if s.infra is not None:
                        arrays[f"infra{k}"] = s.infra
                    arrays[f"pos{k}"] = s.positives
                    arrays[f"frac{k}"] = s.visible_fraction
                    arrays[f"oth{k}"] = s.others
                    arrays[f"meta{k}"] = np.array([s.lux, s.scene_seed])
                np.savez(cache / f"scene_{i:05d}_{cfg.frames_per_scene}.npz", **arrays)
        print(f"rendered {len(todo)} scenes in {time.time() - t0:.0f} s", flush=True)
    out = []
    for i in range(cfg.scenes):
        z = np.load(cache / f"scene_{i:05d}_{cfg.frames_per_scene}.npz")
        samples = []
        for k in range(cfg.frames_per_scene):
            infra = z[f"infra{k}"] if f"infra{k}" in z else None
            lux, seed = z[f"meta{k}"]
            samples.append(
                Sample(z[f"grey{k}"], infra, z[f"pos{k}"], z[f"frac{k}"], z[f"oth{k}"], float(lux), "", int(seed))
            )
        out.append(samples)
    return out


@dataclass
class Item:
    """One training image with positives (K, 3) and ignore regions (M, 3), both u, v, r."""

    img: np.ndarray
    pos: np.ndarray
    ign: np.ndarray
    negatives: np.ndarray | None = None  # bright non-ball spots (u, v) that crops are centred on


def build_items(scenes: list[list[Sample]], cfg: TrainConfig, rng: np.random.Generator) -> list[Item]:
    """Frames (colour grey and infrared) plus, with cfg.reorganize, one reorganized copy of each."""
    streams: dict[str, list[tuple[np.ndarray, Sample]]] = {"grey": [], "infra": []}
    for samples in scenes:
        for s in samples:
            streams["grey"].append((s.grey, s))
            if s.infra is not None:
                streams["infra"].append((s.infra, s))
    items = []
    for stream in streams.values():
        for img, s in stream:
            # Partially hidden balls are ignored rather than taught either way.
            hidden = s.visible_fraction < 0.5
            pos = s.positives[~hidden, :3]
            ign = np.vstack([s.others, s.positives[hidden, :3]])
            negs = augment.hard_negatives(img, np.vstack([pos, ign]), rng=rng)
            items.append(Item(img, pos, ign, negs))
            if cfg.reorganize:
                picks = rng.choice(len(stream), size=2, replace=False)
                sources = [(stream[j][0], stream[j][1].positives, stream[j][1].visible_fraction) for j in picks]
                new, labels = augment.reorganize(
                    img,
                    s.positives[~hidden],
                    ign,
                    sources,
                    rng,
                    augment.PasteParams(adjacent=cfg.adjacent),
                    use_histogram_matching=cfg.histogram_matching,
                )
                items.append(Item(new, labels, ign, negs))
    return items


def batch_of(items: list[Item], cfg: TrainConfig, rng: np.random.Generator) -> tuple[torch.Tensor, ...]:
    hc, wc = CROP_HW[0] // STRIDE, CROP_HW[1] // STRIDE
    xs, hs, rs, ms, ws = [], [], [], [], []
    for j in rng.integers(0, len(items), cfg.batch):
        it = items[int(j)]
        crop, pos, ign = augment.random_crop(it.img, it.pos, it.ign, CROP_HW, rng, hard_negatives=it.negatives)
        xs.append(augment.photometric(crop, rng))
        # The crop's own bright non-ball spots (lamps, strips, dust motes, highlights) after scaling and flips.
        negs = augment.hard_negatives(crop, np.vstack([pos, ign])) if cfg.negative_weight != 1.0 else None
        h, r, m, w = make_targets(pos, ign, hc, wc, negs, cfg.negative_weight)
        hs.append(h)
        rs.append(r)
        ms.append(m)
        ws.append(w)
    t = [torch.from_numpy(np.stack(a)) for a in (xs, hs, rs, ms, ws)]
    return t[0][:, None].contiguous(memory_format=torch.channels_last), t[1], t[2], t[3], t[4]


def loss_fn(out: torch.Tensor, heat: torch.Tensor, reg: torch.Tensor, mask: torch.Tensor, weight: torch.Tensor):
    """CenterNet's penalty-reduced focal loss plus L1 on offset and log radius at the centres."""
    logit = out[:, 0]
    p = torch.sigmoid(logit).clamp(1e-4, 1 - 1e-4)
    pos = heat >= 1.0
    npos = pos.sum().clamp(min=1.0)
    lpos = -(((1 - p) ** 2) * torch.log(p))[pos].sum()
    lneg = -(((1 - heat) ** 4) * (p**2) * torch.log(1 - p) * weight)[~pos].sum()
    m = mask[:, None]
    l_off = (torch.abs(out[:, 1:3] - reg[:, :2]) * m).sum() / npos
    l_rad = (torch.abs(out[:, 3:4] - reg[:, 2:3]) * m).sum() / npos
    return (lpos + lneg) / npos + l_off + 0.5 * l_rad


class _Uint8Input(torch.nn.Module):
    """The exported graph: uint8 grey in, /255 inside, so the caller does no float pass."""

    def __init__(self, net: BallNet) -> None:
        super().__init__()
        self.net = net

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x.float() * (1.0 / 255.0))


def export(net: BallNet, path: Path, metadata: dict[str, str]) -> None:
    """ONNX file with uint8 (N, 1, H, W) input 'image' and output 'maps', metadata attached."""
    import onnx

    wrapper = _Uint8Input(net).eval()
    dummy = torch.zeros(1, 1, 480, 848, dtype=torch.uint8)
    torch.onnx.export(
        wrapper,
        (dummy,),
        str(path),
        input_names=["image"],
        output_names=["maps"],
        dynamic_axes={"image": {0: "n", 2: "h", 3: "w"}, "maps": {0: "n", 2: "h4", 3: "w4"}},
        opset_version=17,
        dynamo=False,
    )
    model = onnx.load(str(path))
    for k, v in metadata.items():
        entry = model.metadata_props.add()
        entry.key, entry.value = k, v
    onnx.save(model, str(path))


def choose_threshold(path: Path, scenes: list[list[Sample]]) -> tuple[float, dict]:
    """Score threshold (0.30 to 0.90 in steps of 0.05) of best F1 on the validation frames (colour and infrared).

    Recall counts balls up to 10 m; precision counts detections on no ball as false (as the benchmark).
    """
    from minebl_ros.core.detection.onnx_detector import OnnxDetector, OnnxParams, decode
    from minebl_ros.core.detection.scoring import match_frame

    det = OnnxDetector(path, OnnxParams(score_threshold=0.05))
    frames = []
    for samples in scenes:
        for s in samples:
            for img in (s.grey, s.infra) if s.infra is not None else (s.grey,):
                frames.append((s, det.raw(img), img.shape))
    best: tuple[float, dict] = (0.5, {"f1": -1.0})
    curve = {}
    for thr in np.round(np.arange(0.30, 0.901, 0.05), 2):
        found = truth = true_det = false_det = 0
        for s, maps, shape in frames:
            dets = decode(maps, math.log(thr / (1.0 - thr)), shape, OnnxParams())
            m = match_frame(dets, s.positives, s.visible_fraction, s.others)
            found += int((m.truth_hit == 1).sum())
            truth += m.n_truth
            true_det += int(m.det_true.sum())
            false_det += int((m.det_true == 0).sum())
        rec, prec = found / max(truth, 1), true_det / max(true_det + false_det, 1)
        f1 = 2.0 * rec * prec / max(rec + prec, 1e-9)
        curve[f"{thr:.2f}"] = {"recall": rec, "precision": prec, "f1": f1}
        if f1 > best[1]["f1"]:
            best = (float(thr), {"threshold": float(thr), "recall": rec, "precision": prec, "f1": f1})
    best[1]["curve"] = curve
    return best


def calibrate(cfg: TrainConfig, out: Path, cache: Path) -> dict:
    """Choose the threshold of an exported model again and rewrite its metadata (weights untouched)."""
    import onnx

    scenes = render_cached(cfg, cache)[cfg.scenes - cfg.val_scenes :]
    thr, val = choose_threshold(out, scenes)
    model = onnx.load(str(out))
    meta = {p.key: p.value for p in model.metadata_props}
    meta["score_threshold"] = f"{thr:.4f}"
    del model.metadata_props[:]
    for k, v in meta.items():
        entry = model.metadata_props.add()
        entry.key, entry.value = k, v
    onnx.save(model, str(out))
    side = out.with_suffix(".json")
    info = json.loads(side.read_text()) if side.exists() else {}
    info.update({"score_threshold": thr, "validation": val})
    side.write_text(json.dumps(info, indent=2) + "\n")
    return info


def train(cfg: TrainConfig, out: Path, cache: Path) -> dict:
    torch.manual_seed(cfg.seed)
    torch.set_num_threads(cfg.threads)
    rng = np.random.default_rng(cfg.seed)
    t0 = time.time()
    scenes = render_cached(cfg, cache)
    train_scenes, val_scenes = scenes[: cfg.scenes - cfg.val_scenes], scenes[cfg.scenes - cfg.val_scenes :]
    items = build_items(train_scenes, cfg, rng)
    print(f"{len(items)} training images ({time.time() - t0:.0f} s)", flush=True)
    # Channels-last convolutions train about 1.4 times faster on one CPU thread than NCHW.
    net = BallNet(cfg.width).to(memory_format=torch.channels_last)
    opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=1e-4)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=cfg.lr, total_steps=cfg.iterations, pct_start=0.05)
    net.train()
    t1 = time.time()
    avg = None
    for it in range(cfg.iterations):
        x, heat, reg, mask, weight = batch_of(items, cfg, rng)
        loss = loss_fn(net(x), heat, reg, mask, weight)
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        value = loss.item()
        avg = value if avg is None else 0.98 * avg + 0.02 * value
        if it % 100 == 0 or it == cfg.iterations - 1:
            print(f"it {it} loss {avg:.3f} {time.time() - t1:.0f} s", flush=True)
    net = net.to(memory_format=torch.contiguous_format).eval()
    out.parent.mkdir(parents=True, exist_ok=True)
    export(net, out, {"score_threshold": "0.5"})
    thr, val = choose_threshold(out, val_scenes)
    export(net, out, {"score_threshold": f"{thr:.4f}", "config": json.dumps(asdict(cfg))})
    info = {
        "config": asdict(cfg),
        "score_threshold": thr,
        "validation": val,
        "train_images": len(items),
        "train_seconds": time.time() - t1,
        "total_seconds": time.time() - t0,
    }
    out.with_suffix(".json").write_text(json.dumps(info, indent=2) + "\n")
    print(json.dumps(info, indent=2), flush=True)
    return info


def main(argv: list[str] | None = None) -> int:
    d = TrainConfig()
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("models/ballnet.onnx"))
    ap.add_argument("--cache", type=Path, default=Path("build/minebl_train"))
    ap.add_argument("--scenes", type=int, default=d.scenes)
    ap.add_argument("--val-scenes", type=int, default=d.val_scenes)
    ap.add_argument("--iterations", type=int, default=d.iterations)
    ap.add_argument("--batch", type=int, default=d.batch)
    ap.add_argument("--lr", type=float, default=d.lr)
    ap.add_argument("--width", type=int, default=d.width, help="trunk channels at stride 4")
    ap.add_argument(
        "--negative-weight", type=float, default=d.negative_weight, help="loss weight at hard-negative cells"
    )
    ap.add_argument("--seed", type=int, default=d.seed)
    ap.add_argument("--no-reorganize", action="store_true", help="ablation: no copy-paste + histogram matching")
    ap.add_argument(
        "--adjacent", type=float, default=d.adjacent, help="share of pasted balls set against bright spots or balls"
    )
    ap.add_argument("--threads", type=int, default=d.threads, help="torch threads (1 keeps a core free)")
    ap.add_argument("--workers", type=int, default=d.workers, help="processes rendering the frames")
    ap.add_argument("--render-only", action="store_true", help="render the training frames into --cache and stop")
    ap.add_argument("--calibrate-only", action="store_true", help="choose the score threshold of --out again")
    a = ap.parse_args(argv)
    if a.scenes <= a.val_scenes or a.iterations < 1 or a.width < 1 or a.negative_weight < 0.0:
        raise TrainError(
            "need scenes > val_scenes, iterations >= 1, width >= 1 and negative_weight >= 0, got "
            f"{a.scenes}, {a.val_scenes}, {a.iterations}, {a.width}, {a.negative_weight}"
        )
    if not 0.0 <= a.adjacent <= 1.0:
        raise TrainError(f"adjacent must be in [0, 1], got {a.adjacent}")
    cfg = TrainConfig(
        scenes=a.scenes,
        val_scenes=a.val_scenes,
        iterations=a.iterations,
        batch=a.batch,
        lr=a.lr,
        width=a.width,
        negative_weight=a.negative_weight,
        seed=a.seed,
        reorganize=not a.no_reorganize,
        adjacent=a.adjacent,
        threads=a.threads,
        workers=max(1, min(a.workers, os.cpu_count() or 1)),
    )
    if a.render_only:
        render_cached(cfg, a.cache)
        return 0
    if a.calibrate_only:
        print(json.dumps(calibrate(cfg, a.out, a.cache)["validation"], indent=2))
        return 0
    train(cfg, a.out, a.cache)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
