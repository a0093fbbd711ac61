"""Two-stage training of FashionNet (SPEC §2.2) with atomic checkpoints and exact resume.

Stage 1 trains the encoder (conv1-conv4, S-ORAlign) and the landmark branch on the heatmap
loss. Stage 2 freezes both (their BatchNorm statistics too), resets optimizer and learning rate
and trains attention, conv5 and the heads on the category (+ attribute) loss, with early
stopping on validation top-1. The best stage-2 checkpoint is finally scored on the test split.

The run folder's files are listed in :mod:`fashionnet.rundir`; ``last.pt`` holds everything
needed to resume (weights, optimizer, scheduler, stage, epoch, early-stopping state, RNG
streams, history).

Multi-process runs (torchrun) use DDP with a DistributedSampler; ``train.batch_size`` is the
global batch. The loss terms and their normalisers come from
:meth:`fashionnet.losses.FashionNetLoss.terms`; each term's local sum is rescaled by its global
normaliser (visible landmarks, labelled categories / attribute entries of the whole global
batch, all-reduced with the sums), so the averaged DDP
gradient equals the gradient of the single-process loss on the same global batch. Only rank 0
writes files.
"""

from __future__ import annotations

import contextlib
import copy
import json
import math
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import nn
from torch.nn.parallel import DistributedDataParallel

from fashionnet import checkpoint as ckpt
from fashionnet import config as cfg
from fashionnet import distributed as dist
from fashionnet import figures as figs
from fashionnet import rundir
from fashionnet.atomic import remove_stale_temps
from fashionnet.baselines import STATE_KEY as LAYOUT_KEY
from fashionnet.baselines import MeanLayout
from fashionnet.estimate import TrainingEstimate, seconds_per_call
from fashionnet.evaluate import evaluate_with_mean_layout, run_evaluation, write_report
from fashionnet.inputs import (
    data_format,
    evaluation_set,
    open_split,
    resolve_data_root,
    training_set,
)
from fashionnet.loader import make_loader
from fashionnet.losses import TERMS, FashionNetLoss
from fashionnet.model import FashionNet
from fashionnet.rundir import BEST_NAME, CONFIG_NAME, FIGURES_DIR, LAST_NAME, RunFolderError
from fashionnet.runtime import (
    Precision,
    build_model,
    check_fits,
    determinism,
    model_hparams,
    seed_everything,
    shard,
    to_device,
)
from fashionnet.vgg import load_vgg16_state_dict
from fashionnet.vocab import MODEL_LABELS

STAGES = (1, 2)
#: Submodules of FashionNet trained in each stage (all others are frozen, in eval mode).
STAGE_MODULES: dict[int, tuple[str, ...]] = {
    1: ("encoder", "landmark_branch"),
    2: ("attention", "conv5", "category_head", "attribute_head"),
}
ATTRIBUTE_HEAD = "attribute_head"
OVERLAY_EXAMPLES = 4


class TrainingDiverged(ValueError):
    """The loss or the weights became NaN or infinite (e.g. a far too large learning rate)."""


@dataclass
class TrainResult:
    """What :func:`train` produced: the run folder, test metrics and written files."""

    run_dir: Path
    test_metrics: dict[str, Any] | None
    report: str
    figures: list[Path]


class LandmarkStage(nn.Module):
    """Encoder + landmark branch of a FashionNet (the stage-1 network; shares parameters)."""

    def __init__(self, model: FashionNet) -> None:
        super().__init__()
        self.encoder = model.encoder
        self.landmark_branch = model.landmark_branch

    def forward(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        return {"heatmaps": self.landmark_branch(self.encoder(x))}


def trained_modules(stage: int, attributes: bool) -> tuple[str, ...]:
    """Names of the submodules optimised in ``stage``."""
    names = STAGE_MODULES[stage]
    if stage == 2 and not attributes:
        names = tuple(n for n in names if n != ATTRIBUTE_HEAD)
    return names


def freeze_for_stage(model: FashionNet, stage: int, attributes: bool) -> list[nn.Parameter]:
    """Set requires_grad for ``stage``; returns the trainable parameters."""
    names = trained_modules(stage, attributes)
    for name, module in model.named_children():
        module.requires_grad_(name in names)
    return [p for p in model.parameters() if p.requires_grad]


def set_train_mode(model: FashionNet, stage: int, attributes: bool) -> None:
    """Train mode for the stage's modules, eval mode (frozen BatchNorm statistics, no
    dropout) for all others."""
    names = trained_modules(stage, attributes)
    for name, module in model.named_children():
        module.train(name in names)


@dataclass
class EarlyStopping:
    """Best validation top-1 so far, its epoch, epochs since then; stop at ``patience``."""

    patience: int
    best: float = -math.inf
    best_epoch: int = 0
    bad_epochs: int = 0
    stopped: bool = False

    def update(self, value: float | None, epoch: int) -> bool:
        """Record one epoch's value (None counts as no improvement); True if it improved."""
        if value is not None and value > self.best:
            self.best, self.best_epoch, self.bad_epochs = value, epoch, 0
            return True
        self.bad_epochs += 1
        self.stopped = self.bad_epochs >= self.patience
        return False

    def state_dict(self) -> dict[str, Any]:
        return {
            "best": self.best,
            "best_epoch": self.best_epoch,
            "bad_epochs": self.bad_epochs,
            "stopped": self.stopped,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.best = float(state["best"])
        self.best_epoch = int(state["best_epoch"])
        self.bad_epochs = int(state["bad_epochs"])
        self.stopped = bool(state["stopped"])


def _progress(iterable, total: int, description: str, enabled: bool) -> Iterator:
    if not enabled:
        return iter(iterable)
    from tqdm import tqdm

    return iter(tqdm(iterable, total=total, desc=description, leave=False, dynamic_ncols=True))


class Trainer:
    """One training run (see the module docstring); use :func:`train`."""

    def __init__(
        self,
        config: cfg.Config,
        run_dir: Path,
        ctx: dist.Context,
        resume_state: dict[str, Any] | None,
        progress: bool,
        log: Callable[[str], None],
    ) -> None:
        self.config = config
        self.run_dir = run_dir
        self.ctx = ctx
        self.log = log
        self.progress = progress and ctx.is_main
        self.device = ctx.device
        self.precision = Precision.for_device(self.device)
        train_cfg = config.train
        if train_cfg.batch_size % ctx.world_size:
            raise ValueError(
                f"train.batch_size {train_cfg.batch_size} must be divisible by the "
                f"{ctx.world_size} processes"
            )
        seed_everything(train_cfg.seed)
        root = resolve_data_root(config.data, ctx)
        fmt = data_format(config.data)
        size = config.model.input_size
        self.train_set = training_set(
            open_split(root, fmt, "train"),
            config.augment.preset,
            size,
            train_cfg.heatmap_sigma,
            train_cfg.seed,
        )
        self.layout = MeanLayout.from_records(self.train_set.base.records)
        self.val_set = evaluation_set(open_split(root, fmt, "val"), size)
        self.data_root, self.data_fmt = root, fmt
        pin = self.device.type == "cuda"
        self.train_loader = make_loader(
            self.train_set,
            batch_size=train_cfg.batch_size // ctx.world_size,
            shuffle=True,
            seed=train_cfg.seed,
            num_workers=train_cfg.workers,
            distributed=ctx.distributed,
            drop_last=False,
            pin_memory=pin,
        )
        self.val_loader = make_loader(
            shard(self.val_set, ctx),
            batch_size=train_cfg.val_batch_size,
            shuffle=False,
            seed=train_cfg.seed,
            num_workers=train_cfg.workers,
            pin_memory=pin,
        )
        if resume_state is not None:  # before anything is allocated
            for hparams in (resume_state["model_hparams"], model_hparams(config.model)):
                check_fits(hparams, resume_state, run_dir / LAST_NAME)
        model = build_model(config.model, train_cfg.heatmap_sigma)
        if config.model.vgg16_weights and resume_state is None:
            load_vgg16_state_dict(model, Path(config.model.vgg16_weights).expanduser())
        self.model = model.to(self.device, memory_format=self.precision.memory_format)
        self.criterion = FashionNetLoss(
            heatmap_sigma=train_cfg.heatmap_sigma, heatmap_loss=train_cfg.heatmap_loss
        ).to(self.device)
        self.history: list[dict[str, Any]] = []
        self.stage = 1
        self.early = EarlyStopping(train_cfg.patience)
        self.resume_state = resume_state
        if resume_state is not None:
            ckpt.load_model_state(self.model, resume_state, run_dir / LAST_NAME)
            self.history = list(resume_state["history"])
            self.stage = resume_state["stage"]
            with ckpt.restoring(run_dir / LAST_NAME, "early_stopping"):
                self.early.load_state_dict(resume_state["early_stopping"])

    # -- one stage ---------------------------------------------------------------------------

    def _stage_setup(self, stage: int):
        train_cfg = self.config.train
        params = freeze_for_stage(self.model, stage, train_cfg.attributes)
        optimizer = torch.optim.Adam(params, lr=train_cfg.lr)
        scheduler = torch.optim.lr_scheduler.StepLR(
            optimizer, step_size=train_cfg.lr_step, gamma=train_cfg.lr_gamma
        )
        scaler = torch.amp.GradScaler(
            self.device.type, enabled=self.precision.dtype == torch.float16
        )
        net: nn.Module = LandmarkStage(self.model) if stage == 1 else self.model
        if self.ctx.distributed:
            ids = [self.device.index] if self.device.type == "cuda" else None
            net = DistributedDataParallel(net, device_ids=ids)
        return net, optimizer, scheduler, scaler

    def _epochs(self, stage: int) -> int:
        return self.config.train.epochs1 if stage == 1 else self.config.train.epochs2

    def _epoch_seed_index(self, stage: int, epoch: int) -> int:
        """Sampler epoch (data order): distinct for every epoch of both stages."""
        return epoch if stage == 1 else self.config.train.epochs1 + epoch

    def _train_epoch(self, stage, net, optimizer, scaler, epoch) -> dict[str, float]:
        train_cfg = self.config.train
        set_train_mode(self.model, stage, train_cfg.attributes)
        self.train_loader.set_epoch(self._epoch_seed_index(stage, epoch))
        totals = torch.zeros(2 * len(TERMS), dtype=torch.float64)
        used = trained_terms(stage, train_cfg.attributes)
        batches = _progress(
            self.train_loader,
            len(self.train_loader),
            f"stage {stage} epoch {epoch + 1}/{self._epochs(stage)}",
            self.progress,
        )
        for index, batch in enumerate(batches):
            totals += self._step(net, optimizer, scaler, batch, used, stage, epoch, index)
        weights = [p.detach().float().abs().max() for p in self.model.parameters()]
        self._check_finite(torch.stack(weights).cpu(), stage, epoch, "its last step", "weights")
        sums, counts = totals[: len(TERMS)], totals[len(TERMS) :]
        result = {
            f"loss_{t}": float(sums[i] / counts[i]) if counts[i] else None
            for i, t in enumerate(TERMS)
            if t in used
        }
        return result

    def _check_finite(self, values, stage, epoch, where, what="loss") -> None:
        """TrainingDiverged when ``values`` (loss sums per term, or weight maxima) hold a NaN
        or an infinity."""
        finite = torch.isfinite(values)
        if bool(finite.all()):
            return
        if what == "loss":
            what = f"the {TERMS[int((~finite).nonzero()[0])]} loss"
        raise TrainingDiverged(
            f"training diverged in stage {stage} epoch {epoch + 1} at {where}: {what} became "
            f"non-finite (NaN or infinite); lower train.lr (--lr, now "
            f"{self.config.train.lr:g}). Nothing of this epoch was saved; {LAST_NAME} (if "
            "any) holds the last finite epoch"
        )

    def _step(self, net, optimizer, scaler, batch, used, stage, epoch, index) -> torch.Tensor:
        """One optimisation step on ``batch`` (the ``index``-th of its epoch); returns the
        global loss sums and counts. TrainingDiverged before the update when a loss sum is
        not finite."""
        batch = to_device(batch, self.device, self.precision)
        with self.precision.autocast(self.device):
            outputs = net(batch["image"])
        losses, counts = self.criterion.terms(outputs, batch, used)
        sums = losses * counts.clamp(min=1)  # the local loss sums (0 for unused terms)
        reduced = dist.all_reduce_sum(torch.cat([sums.detach().float(), counts]))
        host = reduced.double().cpu()  # the same on every rank: all stop together
        self._check_finite(host[: len(TERMS)], stage, epoch, f"batch {index + 1}")
        global_counts = reduced[len(TERMS) :]
        scale = self.ctx.world_size / global_counts.clamp(min=1)
        loss = (sums * scale).sum()
        optimizer.zero_grad(set_to_none=True)
        scaler.scale(loss).backward()
        scaler.step(optimizer)
        scaler.update()
        return host

    def estimate(self, steps: int) -> TrainingEstimate:
        """Time ``steps`` training steps of each stage that has epochs and ``steps``
        evaluation batches (fashionnet.estimate), then put back the weights, BatchNorm
        statistics and RNG streams as they were."""
        train_cfg = self.config.train
        saved = copy.deepcopy(self.model.state_dict())
        rng = ckpt.capture_rng()
        step_seconds = {}
        try:
            for stage in STAGES:
                if not self._epochs(stage):
                    continue
                net, optimizer, _, scaler = self._stage_setup(stage)
                set_train_mode(self.model, stage, train_cfg.attributes)
                used = trained_terms(stage, train_cfg.attributes)
                self.train_loader.set_epoch(self._epoch_seed_index(stage, 0))

                def train_step(batch, net=net, optimizer=optimizer, scaler=scaler, used=used,
                               stage=stage):  # fmt: skip
                    self._step(net, optimizer, scaler, batch, used, stage, 0, 0)

                step_seconds[stage] = seconds_per_call(train_step, self.train_loader, steps)

            def evaluate(batch) -> None:
                batch = to_device(batch, self.device, self.precision)
                with self.precision.autocast(self.device):
                    self.model.predict(batch["image"])

            eval_seconds = seconds_per_call(evaluate, self.val_loader, steps)
        finally:
            self.model.load_state_dict(saved)
            ckpt.restore_rng(rng)
        test_images = len(open_split(self.data_root, self.data_fmt, "test"))
        return TrainingEstimate(
            step_seconds=step_seconds,
            eval_seconds=eval_seconds,
            batches=len(self.train_loader),
            val_batches=len(self.val_loader),
            test_batches=math.ceil(test_images / train_cfg.val_batch_size),
            epochs={stage: self._epochs(stage) for stage in STAGES},
        )

    def _validate(self) -> dict[str, Any]:
        return run_evaluation(
            self.model, self.val_loader, self.device, precision=self.precision, gather=True
        )

    def _state(self, stage, epoch, optimizer, scheduler, scaler) -> dict[str, Any]:
        rng = dist.all_gather_objects(ckpt.capture_rng())
        return {
            "model_hparams": self.model.config,
            "model": _cpu_state_dict(self.model),
            "config": self.config.to_dict(),
            "stage": stage,
            "epoch": epoch,
            "optimizer": optimizer.state_dict(),
            "scheduler": scheduler.state_dict(),
            "scaler": scaler.state_dict(),
            "early_stopping": self.early.state_dict(),
            "rng": rng,
            "history": self.history,
            "world_size": self.ctx.world_size,
            LAYOUT_KEY: self.layout.to_state(),
        }

    def _restore_rng(self) -> None:
        streams = self.resume_state["rng"]
        with ckpt.restoring(self.run_dir / LAST_NAME, "the random streams"):
            own = streams[self.ctx.rank] if len(streams) == self.ctx.world_size else streams[0]
            ckpt.restore_rng(own)

    def run_stage(self, stage: int, resume_state: dict[str, Any] | None) -> None:
        """Train ``stage`` from its start, or from ``resume_state`` (a last.pt of this stage)."""
        net, optimizer, scheduler, scaler = self._stage_setup(stage)
        start = 0
        if resume_state is not None:
            with ckpt.restoring(self.run_dir / LAST_NAME, "the optimizer and schedules"):
                optimizer.load_state_dict(resume_state["optimizer"])
                scheduler.load_state_dict(resume_state["scheduler"])
                scaler.load_state_dict(resume_state["scaler"])
            start = resume_state["epoch"]
        for epoch in range(start, self._epochs(stage)):
            if stage == 2 and self.early.stopped:
                break
            began = time.perf_counter()
            lr = optimizer.param_groups[0]["lr"]
            losses = self._train_epoch(stage, net, optimizer, scaler, epoch)
            val = self._validate()
            scheduler.step()
            improved = stage == 2 and self.early.update(val["top1"], epoch + 1)
            row = {
                "stage": stage,
                "epoch": epoch + 1,
                "lr": lr,
                **losses,
                "val_ne_mean": val["ne"]["mean"],
                "val_top1": val["top1"],
                "val_top3": val["top3"],
                "val_top5": val["top5"],
                **{f"val_{k}": v for k, v in val.items() if k.startswith("attr_recall")},
                "seconds": round(time.perf_counter() - began, 3),
            }
            self.history.append(row)
            state = self._state(stage, epoch + 1, optimizer, scheduler, scaler)
            if self.ctx.is_main:
                if improved:
                    ckpt.save(_best_state(state, val), self.run_dir / BEST_NAME)
                ckpt.save(state, self.run_dir / LAST_NAME)
                rundir.write_logs(self.run_dir, self.history)
                self.log(_epoch_line(row))
            dist.barrier()
            if stage == 2 and self.early.stopped:
                self.log(
                    f"early stopping after stage-2 epoch {epoch + 1}: best top-1 "
                    f"{self.early.best:.4f} at epoch {self.early.best_epoch}"
                )

    def run(self) -> None:
        """Both stages (the resumed one from its checkpoint, earlier ones skipped)."""
        if self.resume_state is not None:
            # the RNG streams as they were when last.pt was written; nothing drawn since
            self._restore_rng()
        for stage in STAGES:
            if stage < self.stage:
                continue
            same = self.resume_state is not None and stage == self.stage
            self.run_stage(stage, self.resume_state if same else None)
        if self.ctx.is_main and not (self.run_dir / BEST_NAME).is_file():
            # no stage-2 epoch ran (epochs2 = 0): the stage-1 model is the best there is
            state = ckpt.load(self.run_dir / LAST_NAME)
            ckpt.save(_best_state(state, None), self.run_dir / BEST_NAME)
        dist.barrier()


def trained_terms(stage: int, attributes: bool) -> tuple[str, ...]:
    """Loss terms optimised in ``stage``."""
    if stage == 1:
        return ("heatmap",)
    return ("category", "attributes") if attributes else ("category",)


def _cpu_state_dict(model: nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}


def _best_state(state: dict[str, Any], val: dict[str, Any] | None) -> dict[str, Any]:
    keys = ("model_hparams", "model", "config", "stage", "epoch", LAYOUT_KEY)
    best = {k: state[k] for k in keys}
    best["val"] = None if val is None else json.loads(json.dumps(_plain_metrics(val)))
    return best


def _plain_metrics(metrics: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in metrics.items() if k != "per_class"}


def _fmt(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.4f}"


def _epoch_line(row: dict[str, Any]) -> str:
    losses = " ".join(f"{k[5:]} {_fmt(v)}" for k, v in row.items() if k.startswith("loss_"))
    return (
        f"stage {row['stage']} epoch {row['epoch']:>3}  lr {row['lr']:.2e}  loss {losses}  "
        f"val NE {_fmt(row['val_ne_mean'])}  top-1 {_fmt(row['val_top1'])}  "
        f"top-3 {_fmt(row['val_top3'])}  ({row['seconds']:.1f} s)"
    )


def _resume_config(
    run_dir: Path,
    requested: cfg.Config | None,
    state: dict[str, Any],
    overrides: dict[str, Any],
) -> cfg.Config:
    """The config to resume with: ``requested`` (None: the checkpoint's with ``overrides``
    applied), unless it differs from the checkpoint's in a setting that changes what is
    computed (then RunFolderError listing the differences)."""
    saved = cfg.from_dict(state["config"], where=str(run_dir / LAST_NAME))
    if requested is None:
        requested = cfg.with_overrides(saved, overrides)
    diff = cfg.differences(saved, requested)
    if diff:
        raise RunFolderError(
            f"cannot resume {str(run_dir)!r} with a different config: " + "; ".join(diff)
        )
    return requested


def train(
    config: cfg.Config | None,
    run_dir: str | Path,
    *,
    resume: bool = False,
    overrides: dict[str, Any] | None = None,
    progress: bool | None = None,
    log: Callable[[str], None] | None = None,
    figures: bool = True,
) -> TrainResult:
    """Train (or resume) a run in ``run_dir`` and score its best checkpoint on the test split.

    Args:
        config: the settings; with ``resume`` None means "as saved in the run", otherwise it
            must match the saved config except for runtime keys (workers, device).
        run_dir: run folder (must be missing or empty unless ``resume``).
        resume: continue from ``run_dir/last.pt``.
        overrides: {"section.key": value} applied to the saved config when ``resume`` and
            ``config`` is None (then compared with it like a given config).
        progress: tqdm bars (default: when stderr is a terminal).
        log: where progress lines go (default: print to stdout on rank 0).
        figures: write the training curve and test overlays.

    Raises:
        RunFolderError, FileNotFoundError (dataset), ValueError (config, data),
        fashionnet.checkpoint.CheckpointError (bad last.pt).
    """
    run_dir = Path(run_dir)
    if config is None and not resume:
        raise ValueError("config must be given for a new run (None is only valid with resume)")
    if overrides and config is not None:
        raise ValueError("overrides apply to a resumed run's saved config: pass config=None")
    if config is not None:
        device_choice = config.train.device
    else:
        device_choice = (overrides or {}).get("train.device", "auto")
    ctx = dist.init(device_choice)
    try:
        return _train(config, run_dir, ctx, resume, overrides or {}, progress, log, figures)
    finally:
        dist.shutdown()


def _train(config, run_dir, ctx, resume, overrides, progress, log, figures) -> TrainResult:
    if log is None:

        def log(line: str) -> None:
            if ctx.is_main:
                print(line, flush=True)
    elif not ctx.is_main:

        def log(line: str) -> None:
            """Only rank 0 reports."""

    if progress is None:
        progress = sys.stderr.isatty()
    with contextlib.ExitStack() as lock:
        problem = _take_run_folder(run_dir, resume, lock, log) if ctx.is_main else None
        problem = dist.broadcast_object(problem)
        if problem:
            raise RunFolderError(problem)
        return _start(config, run_dir, ctx, resume, overrides, progress, log, figures)


def _take_run_folder(run_dir: Path, resume: bool, lock: contextlib.ExitStack, log) -> str | None:
    """Lock the run folder for the run (held until ``lock`` closes), delete the temporary
    files of killed writes and check it; returns the problem, if any."""
    try:
        lock.enter_context(rundir.locked(run_dir))
    except RunFolderError as error:
        return str(error)
    removed = remove_stale_temps(run_dir)
    if removed:
        log(f"removed {len(removed)} temporary files of interrupted writes: {', '.join(removed)}")
    return rundir.prepare_run_folder(run_dir, resume)


def _start(config, run_dir, ctx, resume, overrides, progress, log, figures) -> TrainResult:
    state = None
    if resume:
        state = ckpt.load(run_dir / LAST_NAME) if ctx.is_main else None
        state = dist.broadcast_object(state)
        ckpt.check_resumable(state, run_dir / LAST_NAME)
        config = _resume_config(run_dir, config, state, overrides)
    with determinism(config.train.deterministic):
        return _run(config, run_dir, ctx, state, resume, progress, log, figures)


def _run(config, run_dir, ctx, state, resume, progress, log, figures) -> TrainResult:
    trainer = Trainer(config, run_dir, ctx, state, progress, log)
    if ctx.is_main:
        run_dir.mkdir(parents=True, exist_ok=True)
        rundir.write_text_atomic(run_dir / CONFIG_NAME, cfg.dumps(config))
        if not resume:
            log(
                f"run folder {run_dir}  data {trainer.data_root} ({trainer.data_fmt})  "
                f"device {ctx.device}  processes {ctx.world_size}"
            )
    steps = config.train.estimate_steps
    if steps and not resume:
        log(trainer.estimate(steps).describe(config.train.budget_minutes))
    dist.barrier()
    trainer.run()
    return _finish(trainer, figures)


def _finish(trainer: Trainer, figures: bool) -> TrainResult:
    """Score best.pt on the test split; rank 0 writes metrics.json/md and figures."""
    ctx, run_dir, config = trainer.ctx, trainer.run_dir, trainer.config
    best = ckpt.load(run_dir / BEST_NAME) if ctx.is_main else None
    best = dist.broadcast_object(best)
    ckpt.load_model_state(trainer.model, best, run_dir / BEST_NAME)
    test_set = evaluation_set(
        open_split(trainer.data_root, trainer.data_fmt, "test"), config.model.input_size
    )
    loader = make_loader(
        shard(test_set, ctx),
        batch_size=config.train.val_batch_size,
        shuffle=False,
        seed=config.train.seed,
        num_workers=config.train.workers,
        pin_memory=ctx.device.type == "cuda",
    )
    options = {"precision": trainer.precision, "gather": True}
    metrics = evaluate_with_mean_layout(
        trainer.model, trainer.layout, loader, ctx.device, **options
    )
    written: list[Path] = []
    report = ""
    if ctx.is_main:
        label = MODEL_LABELS[config.model.kind]
        if config.augment.preset != "none":
            label += f" {config.augment.preset}"
        report = write_report(metrics, run_dir, label=label, source=f"{trainer.data_root} test")
        if figures:
            written.append(
                figs.training_curves(trainer.history, run_dir / FIGURES_DIR / "training.png")
            )
            written += figs.dataset_overlays(
                trainer.model, test_set, run_dir / FIGURES_DIR, OVERLAY_EXAMPLES, ctx.device
            )
    dist.barrier()
    return TrainResult(run_dir=run_dir, test_metrics=metrics, report=report, figures=written)
