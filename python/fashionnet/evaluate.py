"""Scoring a model or a checkpoint on a dataset split (SPEC §2.4) and writing the report.

``fashionnet evaluate CHECKPOINT --data ROOT|synthetic --format deepfashion|ctu|inlab`` writes
``metrics.json`` (schema: SPEC §2.5 plus per_class, n_scored, masked_classes, symmetric) and
``metrics.md`` (the paper's tables) into the output folder and prints the tables, with the
training set's mean-layout baseline (``fashionnet.baselines``) scored beside the network
(metrics.json key ``mean_layout``).

Boxes (``bbox``): "annotated" crops every sample to its annotated bbox (the paper's protocol);
"auto" to the box a localiser predicts on the full frame and "full" to the full frame, as a
robot without annotations would. The landmarks are then mapped from that crop's network input
to frame pixels and on into the annotated crop's, so the NE is still normalised by the
annotated bbox; metrics.json gains ``bbox`` (mode, mean IoU of the used boxes with the
annotated ones and the fractions with IoU >= 0.5 and >= 0.75; ``fashionnet.boxes.box_iou``).

Class masking (``mask``): "auto" = none for DeepFashion (and synthetic garments), the union of
the CTU mapping of SPEC §2.4 for CTU, and the union of the classes present in the split for
the in-lab set; "none", "dataset" (union over the split) and "ctu" force one choice.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from fashionnet import boxes
from fashionnet import checkpoint as ckpt
from fashionnet import config as cfg
from fashionnet import distributed as dist
from fashionnet._checks import check_choice
from fashionnet.baselines import MeanLayoutPredictor, comparison_report, layout_for_checkpoint
from fashionnet.data.images import image_size
from fashionnet.data.labels import CTU_CATEGORY_SETS, category_set_mask
from fashionnet.inputs import (
    EVAL_SEED,
    data_format,
    evaluation_set,
    make_transform,
    open_split,
    resolve_data_root,
)
from fashionnet.loader import make_loader
from fashionnet.metrics import EvaluationAccumulator, report
from fashionnet.predictor import load_localiser, locate
from fashionnet.rundir import write_json_atomic, write_text_atomic
from fashionnet.runtime import Precision, model_from_checkpoint, to_device
from fashionnet.vocab import MODEL_LABELS, SYNTHETIC_SOURCE

BASELINE_KEY = "mean_layout"
BBOX_KEY = "bbox"
BBOX_MODES = ("annotated", "auto", "full")
#: IoU levels whose reach metrics.json reports (key ``iou_ge_<level>``).
IOU_LEVELS = (0.5, 0.75)
LOCATE_BATCH = 16
#: Batch key of the per-sample (scale, offset) taking network-input landmarks of the crop
#: the network saw to the annotated crop's input pixels (absent: the annotated crop itself).
SCORE_MAP = "score_map"
MASKS = ("auto", "none", "dataset", "ctu")
ALL_SPLITS = "all"
METRICS_JSON = "metrics.json"
METRICS_MD = "metrics.md"
CTU_ALLOWED = category_set_mask(set().union(*CTU_CATEGORY_SETS.values()))


class OutputExistsError(ValueError):
    """The output folder already holds a report (pass --force to replace it)."""


def allowed_classes(mask: str, fmt: str, records: list[dict] | None) -> Any:
    """The ``allowed`` argument of :class:`EvaluationAccumulator` for a mask choice."""
    check_choice("mask", mask, MASKS)
    if mask == "auto":
        mask = {"deepfashion": "none", "ctu": "ctu", "inlab": "dataset"}[fmt]
    if mask == "none":
        return None
    if mask == "ctu":
        return torch.from_numpy(CTU_ALLOWED)
    union = np.zeros_like(CTU_ALLOWED)
    for record in records or ():
        union |= record["category_set"]
    return torch.from_numpy(union) if union.any() else None


def run_evaluation(
    model,
    loader,
    device: torch.device,
    *,
    precision=None,
    allowed: Any = None,
    symmetric: bool = False,
    gather: bool = False,
    progress: bool = False,
) -> dict[str, Any]:
    """Metrics of ``model`` (a FashionNet, or any object with ``input_size`` and ``predict``)
    over ``loader``'s batches.

    With ``gather`` the per-sample results of all processes are combined first, so every rank
    returns the metrics of the whole (sharded) set.
    """
    options = {"allowed": allowed, "symmetric": symmetric, "gather": gather}
    return _score([model], loader, device, precision, progress, **options)[0]


def evaluate_with_mean_layout(
    model, layout, loader, device: torch.device, **options
) -> dict[str, Any]:
    """``run_evaluation`` of ``model`` plus the mean-layout baseline at the model's input size,
    scored in the same pass over ``loader`` with the same options (key ``mean_layout``, with
    ``n_train``)."""
    precision, progress = options.pop("precision", None), options.pop("progress", False)
    predictors = [model, MeanLayoutPredictor(layout, model.input_size)]
    metrics, baseline = _score(predictors, loader, device, precision, progress, **options)
    baseline["n_train"] = layout.n_train
    return {**metrics, BASELINE_KEY: baseline}


def _score(
    predictors, loader, device, precision, progress, *, allowed=None, symmetric=False, gather=False
) -> list[dict[str, Any]]:
    """The metrics of each predictor over one pass of ``loader``'s batches."""
    precision = precision or Precision.for_device(device)
    accumulators = [
        EvaluationAccumulator(p.input_size, p.input_size, allowed=allowed, symmetric=symmetric)
        for p in predictors
    ]
    batches = loader
    if progress:
        from tqdm import tqdm

        batches = tqdm(loader, total=len(loader), desc="evaluate", leave=False)
    for batch in batches:
        batch = to_device(batch, device, precision)
        truth = {k: v for k, v in batch.items() if isinstance(v, torch.Tensor)}
        for predictor, accumulator in zip(predictors, accumulators, strict=True):
            with precision.autocast(device):
                prediction = predictor.predict(batch["image"])
            landmarks = prediction["landmarks"]
            if SCORE_MAP in batch:
                scale, offset = batch[SCORE_MAP][:, None, 0], batch[SCORE_MAP][:, None, 1]
                landmarks = (landmarks.double() * scale + offset).to(landmarks.dtype)
            accumulator.update(
                landmarks,
                prediction["category_probs"],
                prediction["attribute_probs"],
                truth,
            )
    if gather:
        for accumulator in accumulators:
            accumulator.merge(dist.all_gather_objects(accumulator.state()))
    return [accumulator.compute() for accumulator in accumulators]


def write_report(
    metrics: dict[str, Any], out_dir: str | Path, *, label: str = "Model", source: str = ""
) -> str:
    """Write out_dir/metrics.json and out_dir/metrics.md; returns the plain-text tables."""
    out_dir = Path(out_dir)
    write_json_atomic(out_dir / METRICS_JSON, metrics)
    title = f"# Evaluation: {label}\n\n" + (f"Data: {source}\n\n" if source else "")
    write_text_atomic(out_dir / METRICS_MD, title + _tables(metrics, label))
    return _tables(metrics, label, fmt="plain")


def _tables(metrics: dict[str, Any], label: str, fmt: str = "markdown") -> str:
    baseline = metrics.get(BASELINE_KEY)
    if baseline is None:
        text = report(metrics, label, fmt=fmt)
    else:
        text = comparison_report(metrics, label, baseline, baseline["n_train"], fmt=fmt)
    used = metrics.get(BBOX_KEY)
    if used is None:
        return text
    reach = ", ".join(f"IoU >= {level}: {used[_iou_key(level)]:.1%}" for level in IOU_LEVELS)
    return (
        f"{text.rstrip()}\n\nBoxes: {used['mode']} ({used['source']}); mean "
        f"IoU with the annotated boxes {used['mean_iou']:.3f} over {used['n']} images ({reach}); "
        "NE normalised by the annotated boxes.\n"
    )


def _iou_key(level: float) -> str:
    return f"iou_ge_{level}"


def used_boxes(samples, mode: str, localiser: Any = None) -> np.ndarray:
    """(N, 4) boxes (frame pixels) the crops of ``samples`` are taken from under ``mode``:
    the full frames ("full") or the localiser's boxes on the full frames ("auto")."""
    check_choice("bbox", mode, BBOX_MODES[1:])
    records = samples.records
    if mode == "full":
        return np.stack([boxes.full_frame(*image_size(r["path"])) for r in records])
    from tqdm import tqdm

    found = []
    for start in tqdm(range(0, len(records), LOCATE_BATCH), desc="locate", disable=None):
        indices = range(start, min(start + LOCATE_BATCH, len(records)))
        frames = [samples.load(i)["image"] for i in indices]
        found += locate(localiser, frames, [str(records[i]["path"]) for i in indices])
    return np.stack(found)


def box_report(used: np.ndarray, annotated: np.ndarray, mode: str, source: str) -> dict[str, Any]:
    """metrics.json's ``bbox``: IoU of the ``used`` boxes with the ``annotated`` ones."""
    iou = boxes.box_iou(used, annotated)
    levels = {_iou_key(level): float((iou >= level).mean()) for level in IOU_LEVELS}
    return {"mode": mode, "source": source, "n": len(iou), "mean_iou": float(iou.mean()), **levels}


class ReboxedSet(torch.utils.data.Dataset):
    """Evaluation samples whose network input is the crop of another box.

    Sample i is ``evaluation_set(samples, size)[i]`` (truth in the annotated crop's input
    pixels) with "image" the evaluation crop of ``used[i]`` instead and ``score_map`` the
    (2, 2) float64 [scale, offset] with annotated-input = used-input * scale + offset (through
    frame pixels, ``fashionnet.boxes``). Each image is decoded once."""

    def __init__(self, samples, used: np.ndarray, size: int) -> None:
        if len(used) != len(samples):
            raise ValueError(f"used must hold {len(samples)} boxes, got {len(used)}")
        self.samples, self.used, self.size = samples, np.asarray(used, np.float64), size
        self.transform = make_transform("none", size)

    def __len__(self) -> int:
        return len(self.samples)

    def __getitem__(self, index: int) -> dict[str, Any]:
        sample = self.samples[index]
        seed = [EVAL_SEED, 0, index]  # evaluation_set's rng (preset "none" draws nothing)
        out = self.transform(sample, np.random.default_rng(seed))
        box = self.used[index]
        out["image"] = self.transform({**sample, "bbox": box}, np.random.default_rng(seed))["image"]
        scale_used, offset_used = boxes.crop_affine(box, self.size)
        scale_ann, offset_ann = boxes.crop_affine(sample["bbox"], self.size)
        out[SCORE_MAP] = torch.from_numpy(
            np.stack([scale_used / scale_ann, (offset_used - offset_ann) / scale_ann])
        )
        return out


@dataclass
class EvaluationResult:
    metrics: dict[str, Any]
    report: str
    out_dir: Path


def evaluate_checkpoint(
    checkpoint: str | Path,
    *,
    data: str = SYNTHETIC_SOURCE,
    fmt: str = "deepfashion",
    split: str = "test",
    out_dir: str | Path | None = None,
    symmetric: bool = False,
    mask: str = "auto",
    batch_size: int | None = None,
    workers: int = 0,
    device: str = "auto",
    synthetic_style: str | None = None,
    synthetic_n: int | None = None,
    force: bool = False,
    bbox: str = "annotated",
    localiser: Any = None,
) -> EvaluationResult:
    """Score a checkpoint on a split and write the report (see the module docstring).

    ``bbox`` "annotated", "auto" (needs ``localiser``: a localiser file or an object with
    ``locate(frames)``, see fashionnet.predictor) or "full" picks the boxes the crops come
    from.

    ``split`` "all" scores every image of the dataset. ``data`` "synthetic" means the
    synthetic garments of the checkpoint's config (style and count overridable). ``out_dir``
    defaults to ``<checkpoint folder>/eval-<data>-<split>`` (``-bbox-<bbox>`` appended unless
    annotated); an existing report there is only replaced with ``force``.
    """
    check_choice("bbox", bbox, BBOX_MODES)
    if (bbox == "auto") != (localiser is not None):
        raise ValueError(
            f"--bbox auto needs --localiser PATH and --localiser needs --bbox auto (got --bbox "
            f"{bbox}{'' if localiser is None else ' and a localiser'})"
        )
    checkpoint = Path(checkpoint)
    state = ckpt.load(checkpoint)
    saved = cfg.from_dict(state["config"], where=str(checkpoint))
    data_cfg = saved.data
    data_cfg.source = data
    if data == SYNTHETIC_SOURCE:
        data_cfg.synthetic_style = synthetic_style or data_cfg.synthetic_style
        data_cfg.synthetic_n = synthetic_n or data_cfg.synthetic_n
        name = f"synthetic-{data_cfg.synthetic_style}"
    else:
        data_cfg.format = fmt
        name = Path(data).name or "data"
    data_cfg = cfg.from_dict({"data": asdict(data_cfg)}, where="evaluate options").data
    suffix = "" if bbox == BBOX_MODES[0] else f"-bbox-{bbox}"
    default_out = checkpoint.parent / f"eval-{name}-{split}{suffix}"
    out_dir = Path(out_dir) if out_dir is not None else default_out
    existing = [p.name for p in (out_dir / METRICS_JSON, out_dir / METRICS_MD) if p.exists()]
    if existing and not force:
        raise OutputExistsError(
            f"{str(out_dir)!r} already holds {', '.join(existing)}; choose another --out or "
            "pass --force to replace them"
        )
    ctx = dist.Context(0, 1, 0, dist.resolve_device(device))
    precision = Precision.for_device(ctx.device)
    model = model_from_checkpoint(state, checkpoint)
    model = model.to(ctx.device, memory_format=precision.memory_format)
    root = resolve_data_root(data_cfg, ctx)
    reader_fmt = data_format(data_cfg)
    reader_split = None if split == ALL_SPLITS else split
    samples = open_split(root, reader_fmt, reader_split)
    annotated = np.stack([record["bbox"] for record in samples.records])
    if bbox == BBOX_MODES[0]:
        dataset = evaluation_set(samples, model.input_size)
    else:
        located = load_localiser(localiser, ctx.device) if bbox == "auto" else None
        used = used_boxes(samples, bbox, located)
        dataset = ReboxedSet(samples, used, model.input_size)
    loader = make_loader(
        dataset,
        batch_size=batch_size or saved.train.val_batch_size,
        shuffle=False,
        seed=0,
        num_workers=workers,
        pin_memory=ctx.device.type == "cuda",
    )
    allowed = allowed_classes(mask, reader_fmt, samples.records)
    options = {"precision": precision, "allowed": allowed, "symmetric": symmetric}
    layout = layout_for_checkpoint(state, checkpoint)
    metrics = evaluate_with_mean_layout(model, layout, loader, ctx.device, **options)
    if bbox != BBOX_MODES[0]:
        named = localiser if isinstance(localiser, str | Path) else type(localiser).__name__
        source = "the full frames" if bbox == "full" else f"localiser {named}"
        metrics[BBOX_KEY] = box_report(used, annotated, bbox, source)
    kind = "paper" if state["model_hparams"].get("rotation_invariant", True) else "baseline"
    text = write_report(
        metrics, out_dir, label=MODEL_LABELS[kind], source=f"{root} ({reader_fmt}, split {split})"
    )
    return EvaluationResult(metrics=metrics, report=text, out_dir=out_dir)
