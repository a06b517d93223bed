"""Teacher-student training of SeS-GCN (Sampieri et al., 2022).

1. Train the dense *teacher* (masks all ones) with the MPJPE loss over all forecast frames.
2. Derive per-layer masks ``1[|tanh(W)| > 0.03]`` from the best teacher's ``A`` and ``T``.
3. Train a fresh *student* from scratch with those masks fixed; keep its best validation epoch.

The DCT-MLP (``arch="dctmlp"``, ``forecaster.mlp``) has no sparsity and so no teacher: it trains
the student phase alone (``student.pt``), with its own optimiser settings
(``TrainConfig.for_arch("dctmlp")``).

Adam (weight decay 1e-5) with a step learning-rate decay (gamma 0.1) at fixed fractions of each
phase (the official CHICO milestones [10, 25, 30, 40] of 60 epochs). Under a time budget a phase
ends early and its schedule follows elapsed time instead of epochs, so the decay still happens.
Every epoch writes ``last.pt`` (resume from it) and a row of ``log.csv``.
"""

from __future__ import annotations

import csv
import json
import math
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import torch

from forecaster import checkpoint
from forecaster.augment import AugmentConfig, augment_windows, extra_frames, mirror_poses
from forecaster.data import Windows, _layout_of
from forecaster.layout import CHICO_LAYOUT
from forecaster.errors import ForecasterError, choices
from forecaster.mlp import ARCH as MLP_ARCH
from forecaster.mlp import MLPConfig
from forecaster.models import (
    ARCHITECTURES,
    GCNConfig,
    GCNForecasterNet,
    count_nonzero,
    count_parameters,
    teacher_masks,
)

#: Output frame indices reported as 400 ms and 1000 ms (25 fps), as the official code does.
INDEX_400MS = 9
INDEX_1000MS = 24
MM = 1000.0

LOG_FIELDS = ("phase", "epoch", "lr", "train_mpjpe_mm", "val_mpjpe_mean_mm", "val_400ms_mm",
              "val_1000ms_mm", "elapsed_s", "best")


@dataclass(frozen=True)
class PhaseConfig:
    """Optimisation settings of one phase (teacher or student)."""

    epochs: int = 25
    """Maximum epochs (the time budget may end the phase sooner)."""
    batch_size: int = 64
    """Windows per step (64 learnt faster per CPU second than the official 256)."""
    lr: float = 0.1
    """Adam learning rate (the official Human3.6M value; CHICO's 1e-2 learnt slowly here)."""
    milestones: tuple[float, ...] = (10 / 60, 25 / 60, 30 / 60, 40 / 60)
    """Progress fractions at which the learning rate is multiplied by ``gamma``."""
    gamma: float = 0.1
    """Learning-rate decay factor."""
    weight_decay: float = 1e-5
    """Adam weight decay."""
    decay_adjacency: bool = True
    """Apply the weight decay to the graph matrices A and T too (the official recipe). With
    Adam's L2 decay, entries a layer does not need shrink towards zero, so a decayed teacher's
    masks also prune whole layers that its residual path can bypass (BatchNorm after the graph
    mixing undoes the shrinking, so such layers still work in the teacher)."""


#: The DCT-MLP's single phase, as in the shipped run: Adam at 1e-3 (the rate of its first
#: trial on the validation clips; the graph networks' 0.1 is far too large for an MLP), decayed
#: at 60 % and 85 % of the phase (``docs/results/forecaster_walking.md``).
MLP_PHASE = PhaseConfig(epochs=60, lr=1e-3, milestones=(0.6, 0.85))


@dataclass(frozen=True)
class TrainConfig:
    """Everything a teacher-student run depends on (saved with its checkpoints)."""

    arch: str = "sesgcn"
    """Architecture: ``forecaster.models.ARCHITECTURES`` or ``"dctmlp"`` (``forecaster.mlp``)."""
    predict_offsets: bool = True
    """Forecast displacements from the last observed pose (see ``GCNConfig``)."""
    displacement_input: bool = True
    """Feed earlier frames as displacements from the last one (see ``GCNConfig``)."""
    teacher: PhaseConfig = field(default_factory=PhaseConfig)
    """Dense teacher phase."""
    student: PhaseConfig = field(default_factory=lambda: PhaseConfig(epochs=20))
    """Sparse student phase."""
    mirror: bool = True
    """Mirror a random half of every batch left-right (body-frame y -> -y, sides swapped)."""
    mirror_joints: tuple[int, ...] = (0, 4, 5, 6, 1, 2, 3, 7, 8, 12, 13, 14, 9, 10, 11)
    """Joint each joint becomes under mirroring (CHICO order: hips, knees, ankles, shoulders,
    elbows and wrists swap sides)."""
    rotate_deg: float = AugmentConfig.rotate_deg
    """Augmentation: turn each training window about z in its body frame by up to this many
    degrees (a heading estimate that far off; see ``forecaster.augment``); 0: off."""
    time_scale: tuple[float, float] = AugmentConfig.time_scale
    """Augmentation: replay each training window at a speed factor drawn from (low, high) by
    resampling it; (1, 1): off."""
    bone_scale: float = AugmentConfig.bone_scale
    """Augmentation: scale each bone (left and right alike) by up to +-this fraction; 0: off."""
    joint_offset: float = AugmentConfig.joint_offset
    """Augmentation: std (m) of a per-window constant offset of each joint but the pelvis
    (other sensors' joint conventions); 0: off."""
    input_noise: float = AugmentConfig.input_noise
    """Augmentation: std (m) of noise on the observed joints (a noisy sensor); 0: off."""
    input_dropout: float = AugmentConfig.input_dropout
    """Augmentation: probability that an observed frame is lost (repeats); 0: off."""
    sensor_spread: bool = AugmentConfig.sensor_spread
    """Augmentation: each window draws its noise std and loss probability up to the two above
    (a range of sensors, exact included) instead of using them for every window."""
    sensor_clean: float = AugmentConfig.sensor_clean
    """Augmentation: fraction of windows the sensor corruption leaves exact; 0: none."""
    distill: float = 0.0
    """Weight ``w`` of the teacher's forecast as a second target of the student:
    ``(1 - w) MPJPE(truth) + w MPJPE(teacher)``. 0 is the official recipe, where the teacher
    only gives the masks; the teacher's forecast carries what its deep layers learnt even when
    the masks remove them from the student."""
    distill_from: str | None = None
    """Checkpoint of another trained forecaster (any architecture of the same layout, e.g. the
    DCT-MLP) whose forecasts are the student's second target instead of the run's own teacher
    (weight ``distill``); works with ``init_student``."""
    mask_threshold: float = 0.03
    """Keep an adjacency entry when ``|tanh(w)|`` exceeds this."""
    seed: int = 0
    """Seeds initialisation, dropout and shuffling."""
    device: str = "cpu"
    """Torch device."""
    threads: int = 1
    """Torch CPU threads."""
    time_budget_s: float | None = None
    """Wall-clock budget of the whole run: loading the clips, both phases and their checkpoints
    (None: run every epoch). An epoch starts only when the longest epoch so far would still end
    inside its phase's share, so a run ends within the budget."""
    teacher_share: float = 0.5
    """Fraction of the time budget given to the teacher."""
    init_student: str | None = None
    """Fine-tune this student checkpoint (its weights and masks) instead of training a teacher
    and a fresh student: the teacher phase is skipped, the student phase gets the whole budget
    and keeps the checkpoint's sparsity (and so its folded layers and latency)."""
    progress: bool = True
    """Show a tqdm progress bar."""
    mlp_hidden: int = MLPConfig.hidden
    """DCT-MLP only: width of the residual MLP."""
    mlp_blocks: int = MLPConfig.blocks
    """DCT-MLP only: residual blocks."""
    dct_coefficients: int = MLPConfig.dct_coefficients
    """DCT-MLP only: forecast DCT coefficients per coordinate."""
    mlp_pose_weight: float = MLPConfig.pose_weight
    """DCT-MLP only: weight of the last observed pose among the inputs."""

    @classmethod
    def for_arch(cls, arch: str, **overrides) -> "TrainConfig":
        """Defaults for ``arch``: the DCT-MLP's single phase is :data:`MLP_PHASE`."""
        if arch == MLP_ARCH:
            overrides.setdefault("student", MLP_PHASE)
        return cls(arch=arch, **overrides)

    @property
    def is_mlp(self) -> bool:
        return self.arch == MLP_ARCH

    def model_config(self) -> GCNConfig | MLPConfig:
        """The network configuration this run trains."""
        if self.is_mlp:
            return MLPConfig(hidden=self.mlp_hidden, blocks=self.mlp_blocks,
                             dct_coefficients=self.dct_coefficients,
                             pose_weight=self.mlp_pose_weight)
        return GCNConfig.for_arch(self.arch, predict_offsets=self.predict_offsets,
                                  displacement_input=self.displacement_input)

    @property
    def augment(self) -> AugmentConfig:
        """The augmentation ranges of this run."""
        return AugmentConfig(rotate_deg=self.rotate_deg, time_scale=tuple(self.time_scale),
                             bone_scale=self.bone_scale, joint_offset=self.joint_offset,
                             input_noise=self.input_noise, input_dropout=self.input_dropout,
                             sensor_spread=self.sensor_spread, sensor_clean=self.sensor_clean)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["mirror_joints"] = list(self.mirror_joints)
        d["time_scale"] = list(self.time_scale)
        for phase in ("teacher", "student"):
            d[phase]["milestones"] = list(d[phase]["milestones"])
        return d


@dataclass(frozen=True)
class TrainResult:
    """Files and figures of a finished run."""

    teacher_path: Path | None
    """The teacher (the fine-tuned checkpoint with ``init_student``; None for the DCT-MLP)."""
    student_path: Path
    log_path: Path
    teacher_val: dict
    student_val: dict
    teacher_epochs: int
    student_epochs: int
    wall_s: float
    parameters: int
    nonzero: int


def masked_mpjpe(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Per-frame MPJPE ``(T,)`` over recorded joints: ``pred``/``target`` ``(N, T, V, 3)``."""
    err = torch.linalg.vector_norm(pred - target, dim=-1) * mask
    return err.sum(dim=(0, 2)) / mask.sum(dim=(0, 2)).clamp_min(1)


def _loss(pred, target, mask) -> torch.Tensor:
    err = torch.linalg.vector_norm(pred - target, dim=-1) * mask
    return err.sum() / mask.sum().clamp_min(1)


@torch.no_grad()
def validate(net: GCNForecasterNet, data: tuple[torch.Tensor, ...], chunk: int = 2048) -> dict:
    """Masked MPJPE (mm) at 400 ms, 1000 ms and over the horizon on body-frame tensors."""
    net.eval()
    past, future, mask = data
    err_sum = torch.zeros(future.shape[1], device=past.device)
    count = torch.zeros(future.shape[1], device=past.device)
    for i in range(0, past.shape[0], chunk):
        pred = net(past[i:i + chunk])
        m = mask[i:i + chunk]
        err_sum += (torch.linalg.vector_norm(pred - future[i:i + chunk], dim=-1) * m).sum((0, 2))
        count += m.sum((0, 2))
    per_frame = (err_sum / count.clamp_min(1) * MM).cpu().numpy()
    return {"mpjpe_mean": float(per_frame.mean()), "mpjpe_400ms": float(per_frame[INDEX_400MS]),
            "mpjpe_1000ms": float(per_frame[INDEX_1000MS])}


def mirror_half(past: torch.Tensor, future: torch.Tensor, mask: torch.Tensor,
                swap: torch.Tensor, gen: torch.Generator) -> tuple[torch.Tensor, ...]:
    """Mirror a random half of a body-frame batch about the x-z plane (y -> -y, left <-> right),
    an operator as plausible as the original (left-handed for right-handed)."""
    flip = torch.rand(past.shape[0], generator=gen) < 0.5
    if not bool(flip.any()):
        return past, future, mask
    past, future, mask = past.clone(), future.clone(), mask.clone()
    past[flip] = mirror_poses(past[flip], swap)
    future[flip] = mirror_poses(future[flip], swap)
    mask[flip] = mask[flip][:, :, swap]
    return past, future, mask


def _tensors(w: Windows, device: str) -> tuple[torch.Tensor, ...]:
    return _as_tensors(*w.body_frame(), device)


def _as_tensors(past, future, mask, device: str) -> tuple[torch.Tensor, ...]:
    return (torch.from_numpy(np.ascontiguousarray(past)).to(device),
            torch.from_numpy(np.ascontiguousarray(future)).to(device),
            torch.from_numpy(mask.astype(np.float32)).to(device))


class _AugmentedBatches:
    """Training windows drawn afresh for every batch (``forecaster.augment``): world-frame
    windows in, body-frame tensors out. One numpy generator per epoch, seeded by
    ``(seed, phase, epoch)``, so a resumed run sees the same data. Augmenting batch by batch
    keeps the arrays small (a whole-epoch draw was many times slower on a busy CPU)."""

    def __init__(self, windows: Windows, config: TrainConfig, phase: str, layout,
                 epoch: int) -> None:
        self.windows, self.config, self.layout = windows, config, layout
        phase_id = ("teacher", "student").index(phase)
        self.rng = np.random.default_rng([config.seed, phase_id, epoch])

    def __len__(self) -> int:
        return len(self.windows)

    def take(self, idx: torch.Tensor) -> tuple[torch.Tensor, ...]:
        rows = idx.cpu().numpy()
        w = self.windows
        return _as_tensors(*augment_windows(w.past[rows], w.future[rows], w.mask[rows],
                                            self.config.augment, self.rng, self.layout),
                           self.config.device)


class _FixedBatches:
    """Training tensors that stay the same every epoch (no augmentation)."""

    def __init__(self, tensors: tuple[torch.Tensor, ...]) -> None:
        self.tensors = tensors

    def __len__(self) -> int:
        return int(self.tensors[0].shape[0])

    def take(self, idx: torch.Tensor) -> tuple[torch.Tensor, ...]:
        idx = idx.to(self.tensors[0].device)
        return tuple(t[idx] for t in self.tensors)


def _training_data(train_windows: Windows, val_windows: Windows, config: TrainConfig,
                   phase: str):
    """A function of the epoch giving the phase's training batches (``take(idx)``): fixed
    tensors, or with augmentation on, windows drawn afresh per batch. Training windows may
    carry more future frames than the forecast (time scaling reads them); the forecast length
    is the validation windows'."""
    layout = _layout_of(val_windows)
    aug = config.augment
    need = layout.output_frames + (extra_frames(aug, layout) if aug.active else 0)
    if train_windows.future.shape[1] < need:
        raise ForecasterError(f"training windows have {train_windows.future.shape[1]} future "
                              f"frames; time scale up to {aug.time_scale[1]} needs {need} (cut "
                              f"them with forecaster.augment.extra_frames more)")
    if not aug.active:
        t_out = layout.output_frames
        fixed = _FixedBatches(_tensors(Windows(
            train_windows.past, train_windows.future[:, :t_out], train_windows.mask[:, :t_out],
            train_windows.clip, train_windows.clips), config.device))
        return lambda _epoch: fixed
    return lambda epoch: _AugmentedBatches(train_windows, config, phase, layout, epoch)


class _Run:
    """State of one training run in ``out_dir`` (phases, resume, logging)."""

    def __init__(self, out_dir: Path, config: TrainConfig) -> None:
        self.out = out_dir
        self.config = config
        self.last_path = out_dir / "last.pt"
        self.log_path = out_dir / "log.csv"
        self.carry: dict = {}  # saved into every last.pt (e.g. the finished teacher's figures)

    def log(self, row: dict) -> None:
        new = not self.log_path.exists()
        with self.log_path.open("a", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=LOG_FIELDS)
            if new:
                writer.writeheader()
            writer.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v)
                             for k, v in row.items()})

    def fit(self, phase: str, net: GCNForecasterNet, pc: PhaseConfig, train_data, val_data,
            budget_s: float | None, resume: dict | None, gen: torch.Generator,
            teacher: GCNForecasterNet | None = None) -> dict:
        """Train ``net`` for one phase (with ``teacher``, distilled from it with weight
        ``config.distill``); returns ``{"val": best, "epochs": n, "elapsed": s}``.

        ``train_data``: a function of the epoch returning its batches (see
        :func:`_training_data`)."""
        graph = [p for g in net.graphs() for p in (g.temporal, g.spatial)]
        graph_ids = {id(p) for p in graph}
        others = [p for p in net.parameters() if id(p) not in graph_ids]
        opt = torch.optim.Adam(
            [{"params": others},
             {"params": graph, "weight_decay": pc.weight_decay if pc.decay_adjacency else 0.0}],
            lr=pc.lr, weight_decay=pc.weight_decay)
        best_path = self.out / f"{phase}.pt"
        epoch, elapsed, best = 0, 0.0, {"mpjpe_mean": math.inf}
        longest = 0.0  # longest epoch so far (s): the next one must fit in what is left
        if resume is not None and "optimizer" in resume:
            opt.load_state_dict(resume["optimizer"])
            epoch, elapsed, best = resume["epoch"], resume["elapsed"], resume["best"]
        n = len(train_data(epoch))
        swap = torch.tensor(self.config.mirror_joints, device=self.config.device)
        from tqdm.auto import tqdm

        phase_start = time.perf_counter() - elapsed  # wall clock, resumed time included
        epoch_end = phase_start + elapsed
        while epoch < pc.epochs and (budget_s is None or (
                budget_s > 0 and elapsed + longest <= budget_s)):
            progress = max(epoch / pc.epochs, 0.0 if budget_s is None else elapsed / budget_s)
            lr = pc.lr * pc.gamma ** sum(progress >= m for m in pc.milestones)
            for group in opt.param_groups:
                group["lr"] = lr
            net.train()
            data = train_data(epoch)
            order = torch.randperm(n, generator=gen)
            total, seen = 0.0, 0
            bar = tqdm(range(0, n, pc.batch_size), desc=f"{phase} {epoch + 1}/{pc.epochs}",
                       leave=False, disable=not self.config.progress)
            for i in bar:
                idx = order[i:i + pc.batch_size]
                past, future, mask = data.take(idx)
                if self.config.mirror:
                    past, future, mask = mirror_half(past, future, mask, swap, gen)
                pred = net(past)
                loss = _loss(pred, future, mask)
                if teacher is not None:
                    with torch.no_grad():
                        target = teacher(past)
                    w = self.config.distill
                    loss = (1.0 - w) * loss + w * _loss(pred, target, mask)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                total += float(loss.detach()) * len(idx)
                seen += len(idx)
                bar.set_postfix(mpjpe_mm=f"{total / seen * MM:.1f}")
            val = validate(net, val_data)
            epoch += 1
            improved = val["mpjpe_mean"] < best["mpjpe_mean"]
            if improved:
                best = dict(val, epoch=epoch)
                checkpoint.save(best_path, net, {"phase": phase, "epoch": epoch, "val": best,
                                                 "train_config": self.config.to_dict()})
            now = time.perf_counter()  # an epoch's time includes the previous one's last.pt
            longest, epoch_end = max(longest, now - epoch_end), now
            elapsed = now - phase_start
            self.log({"phase": phase, "epoch": epoch, "lr": lr, "train_mpjpe_mm": total / seen * MM,
                      "val_mpjpe_mean_mm": val["mpjpe_mean"], "val_400ms_mm": val["mpjpe_400ms"],
                      "val_1000ms_mm": val["mpjpe_1000ms"], "elapsed_s": elapsed,
                      "best": int(improved)})
            checkpoint.save(self.last_path, net, {
                "phase": phase, "epoch": epoch, "elapsed": elapsed, "best": best,
                "optimizer": opt.state_dict(), "generator": gen.get_state(),
                "rng": torch.get_rng_state(), "train_config": self.config.to_dict(),
                **self.carry})
        return {"val": best, "epochs": epoch, "elapsed": elapsed}


#: Entries of a ``last.pt`` training state beside the checkpoint's own.
STATE_KEYS = ("phase", "epoch", "elapsed", "best", "optimizer", "generator", "rng",
              "train_config")


def resume_state(out: Path, config: TrainConfig) -> dict | None:
    """The training state ``out/last.pt`` to resume from (None if there is none), checked.

    It is read and checked before a run writes anything, so a broken or foreign file stops
    the run with a clear error and leaves the folder as it was.
    """
    path = Path(out) / "last.pt"
    if not path.exists():
        return None
    state = checkpoint.read(path)
    missing = [k for k in STATE_KEYS if k not in state]
    if missing or state["phase"] not in ("teacher", "student") \
            or not isinstance(state["train_config"], dict):
        raise ForecasterError(f"{str(path)!r} is a checkpoint but not a training state "
                              f"(missing {', '.join(missing) or 'a valid phase'}); remove it or "
                              f"pass --no-resume")
    if state["train_config"].get("arch") != config.arch:
        raise ForecasterError(f"{path} belongs to a {state['train_config'].get('arch')!r} run; "
                              f"use another --out or the same architecture")
    if state["phase"] == "student" and config.init_student is None and not config.is_mlp:
        checkpoint.read(Path(out) / "teacher.pt")  # the finished teacher the student needs
    return state


def train(train_windows: Windows, val_windows: Windows, out_dir: str | Path,
          config: TrainConfig = TrainConfig(), resume: bool = True,
          setup_s: float = 0.0) -> TrainResult:
    """Teacher-student training into ``out_dir`` (``teacher.pt``, ``student.pt``, ``log.csv``).

    With ``resume`` a run continues from ``out_dir/last.pt`` if one is there. ``setup_s``: time
    already spent on the run (loading the clips), taken from ``config.time_budget_s``.
    """
    if config.arch not in ARCHITECTURES and not config.is_mlp:
        raise ForecasterError(f"unknown architecture {config.arch!r}; "
                              f"valid: {choices(tuple(ARCHITECTURES) + (MLP_ARCH,))}")
    if len(train_windows) == 0 or len(val_windows) == 0:
        raise ForecasterError(f"need training and validation windows, got {len(train_windows)} "
                              f"and {len(val_windows)} (clips shorter than 35 frames give none)")
    if not 0.0 <= config.distill < 1.0:
        raise ForecasterError(f"distill weight must be in [0, 1), got {config.distill}")
    if config.is_mlp and config.distill > 0 and config.distill_from is None:
        raise ForecasterError("the DCT-MLP trains without a teacher, so there is nothing to "
                              "distil; leave --distill at 0 or pass --distill-from")
    if config.distill_from is not None and config.distill <= 0:
        raise ForecasterError("--distill-from needs a --distill weight in (0, 1)")
    distill_net = None if config.distill_from is None else checkpoint.load_net(  # fails early
        config.distill_from, expect_layout=config.model_config().layout)
    if config.mirror and len(config.mirror_joints) != train_windows.past.shape[2]:
        raise ForecasterError(f"mirror_joints has {len(config.mirror_joints)} entries for "
                              f"{train_windows.past.shape[2]} joints")
    out = Path(out_dir)
    state = resume_state(out, config) if resume else None  # before anything is written
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(config.threads)
    run = _Run(out, config)
    (out / "config.json").write_text(json.dumps(config.to_dict(), indent=2))
    wall_start = time.perf_counter() - setup_s
    train_data = {phase: _training_data(train_windows, val_windows, config, phase)
                  for phase in ("teacher", "student")}
    val_data = _tensors(val_windows, config.device)
    net_config = config.model_config()

    gen = torch.Generator().manual_seed(config.seed)

    # Teacher (skipped when a previous run already finished it, when fine-tuning, and for the
    # DCT-MLP, which has no masks to derive).
    init = _initial_student(config, net_config)
    if init is not None or config.is_mlp:
        teacher = {"val": {} if init is None else dict(
            validate(init.to(config.device), val_data), epoch=0), "epochs": 0, "elapsed": 0.0}
        if state is not None and state["phase"] != "student":
            raise ForecasterError(f"{run.last_path} is from a run with a teacher phase; use "
                                  f"another --out to fine-tune")
    elif state is not None and state["phase"] == "student":
        best = checkpoint.read(out / "teacher.pt")
        teacher = {"val": best["val"], "epochs": int(state["teacher_epochs"]),
                   "elapsed": float(state["teacher_elapsed"])}
    else:
        torch.manual_seed(config.seed)
        net = GCNForecasterNet(net_config).to(config.device)
        _restore(net, gen, state)
        budget = None if config.time_budget_s is None else max(
            config.time_budget_s - (time.perf_counter() - wall_start), 0.0) * config.teacher_share
        teacher = run.fit("teacher", net, config.teacher, train_data["teacher"], val_data,
                          budget, state, gen)
        state = None
    overhead = time.perf_counter() - wall_start - teacher["elapsed"]  # setup (this process)
    run.carry = {"teacher_elapsed": teacher["elapsed"], "teacher_epochs": teacher["epochs"]}

    # Student: fresh weights, masks from the best teacher, fixed (or the given student's).
    torch.manual_seed(config.seed + 1)
    if init is not None:
        net, teacher_net = init.to(config.device), None
    elif config.is_mlp:
        net, teacher_net = checkpoint.build_net(net_config).to(config.device), None
    else:
        net = GCNForecasterNet(net_config).to(config.device)
        teacher_net = checkpoint.load_net(out / "teacher.pt",
                                          expect_layout=None).to(config.device)
        masks = teacher_masks(teacher_net, config.mask_threshold)
        net.set_masks([(t.to(config.device), s.to(config.device)) for t, s in masks])
    resume_student = state if state is not None and "optimizer" in state else None
    _restore(net, gen, resume_student)
    budget = None if config.time_budget_s is None else max(
        config.time_budget_s - teacher["elapsed"] - max(overhead, 0.0), 0.0)
    if resume_student is None:  # mark the teacher as done before the first student epoch
        checkpoint.save(run.last_path, net, {"phase": "student", "train_config": config.to_dict(),
                                             **run.carry})
    if distill_net is not None:  # another trained forecaster as the second target
        teacher_net = distill_net.to(config.device)
    student = run.fit("student", net, config.student, train_data["student"], val_data, budget,
                      resume_student, gen,
                      teacher_net.eval() if config.distill > 0 and teacher_net else None)
    if not (out / "student.pt").exists():
        raise ForecasterError("the student never finished an epoch (time budget too small?)")
    final = checkpoint.load_net(out / "student.pt", expect_layout=None)
    teacher_path = (Path(config.init_student) if init is not None else
                    None if config.is_mlp else out / "teacher.pt")
    return TrainResult(teacher_path, out / "student.pt", run.log_path, teacher["val"],
                       student["val"], teacher["epochs"], student["epochs"],
                       time.perf_counter() - wall_start, count_parameters(final),
                       count_nonzero(final))


def _initial_student(config: TrainConfig, net_config) -> GCNForecasterNet | None:
    """The student to fine-tune (``config.init_student``; weights and masks), checked against
    the run's configuration; None when the run trains a teacher and a fresh student."""
    if config.init_student is None:
        return None
    if config.distill > 0 and config.distill_from is None:
        raise ForecasterError("--init-student skips the teacher, so there is nothing to "
                              "distil; leave --distill at 0 or pass --distill-from")
    net = checkpoint.load_net(config.init_student)
    if config.is_mlp or net.config.arch == MLP_ARCH:
        if net.config != net_config:
            raise ForecasterError(f"{config.init_student!r} is a {net.config} model; this run "
                                  f"trains {net_config}")
        return net
    want = (net_config.arch, net_config.predict_offsets, net_config.displacement_input)
    got = (net.config.arch, net.config.predict_offsets, net.config.displacement_input)
    if got != want:
        raise ForecasterError(f"{config.init_student!r} is a {got} model (arch, offsets, "
                              f"displacement input); this run trains {want}")
    return net


def _restore(net: GCNForecasterNet, gen: torch.Generator, state: dict | None) -> None:
    """Load weights and random states of an interrupted phase from ``last.pt``."""
    if state is None:
        return
    net.load_state_dict(state["state_dict"])
    gen.set_state(state["generator"])
    torch.set_rng_state(state["rng"])


def train_from_specs(data: list[str], out_dir: str | Path, val: list[str] | None = None,
                     config: TrainConfig = TrainConfig(),
                     stride: int | dict[str, int] = 1, resume: bool = True) -> TrainResult:
    """Load clips (``hrc_env.motion`` specs), split them by clip and :func:`train`.

    Without ``val``, clips are split by :func:`forecaster.data.split_role` (CHICO's official
    subjects, the recorded validation clips of FACTS.md); CHICO test subjects are left out.
    """
    from forecaster.data import expand_specs, load_motions, make_windows, split_specs

    if resume:
        resume_state(Path(out_dir), config)  # fail before minutes of clip loading
    specs = expand_specs(data)
    if val is None:
        groups = split_specs(specs)
        train_specs, val_specs = groups["train"], groups["val"]
    else:
        val_specs = expand_specs(val)
        train_specs = [s for s in specs if s not in set(val_specs)]
    if not val_specs:
        raise ForecasterError("no validation clips: pass --val SPEC... (the default split only "
                              "knows CHICO subjects and the recorded clips of ../shared/motion)")
    start = time.perf_counter()
    extra = extra_frames(config.augment) if config.augment.active else 0
    layout = replace(CHICO_LAYOUT, output_frames=CHICO_LAYOUT.output_frames + extra)
    tw = make_windows(load_motions(train_specs), layout, stride=stride)
    vw = make_windows(load_motions(val_specs), stride=1)
    (Path(out_dir)).mkdir(parents=True, exist_ok=True)
    (Path(out_dir) / "data.json").write_text(json.dumps(
        {"train": train_specs, "val": val_specs, "train_windows": len(tw),
         "val_windows": len(vw), "stride": stride}, indent=2))
    return train(tw, vw, out_dir, config, resume=resume, setup_s=time.perf_counter() - start)


def phase_config(base: PhaseConfig, **overrides) -> PhaseConfig:
    """``base`` with the non-None ``overrides``."""
    return replace(base, **{k: v for k, v in overrides.items() if v is not None})
