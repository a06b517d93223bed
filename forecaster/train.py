"""Teacher-student training of SeS-GCN (Sampieri et al., 2022).

1. Train the dense *teacher* (masks all ones) with the MPJPE loss over all forecast frames.
2. Derive per-layer masks ``1[|tanh(W)| > 0.03]`` from the best teacher's ``A`` and ``T``.
3. Train a fresh *student* from scratch with those masks fixed; keep its best validation epoch.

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
from forecaster.data import Windows
from forecaster.errors import ForecasterError, choices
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


@dataclass(frozen=True)
class TrainConfig:
    """Everything a teacher-student run depends on (saved with its checkpoints)."""

    arch: str = "sesgcn"
    """Architecture (see ``forecaster.models.ARCHITECTURES``)."""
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
    distill: float = 0.0
    """Weight ``w`` of the teacher's forecast as a second target of the student:
    ``(1 - w) MPJPE(truth) + w MPJPE(teacher)``. 0 is the official recipe, where the teacher
    only gives the masks; the teacher's forecast carries what its deep layers learnt even when
    the masks remove them from the student."""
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
    progress: bool = True
    """Show a tqdm progress bar."""

    def to_dict(self) -> dict:
        d = asdict(self)
        d["mirror_joints"] = list(self.mirror_joints)
        for phase in ("teacher", "student"):
            d[phase]["milestones"] = list(d[phase]["milestones"])
        return d


@dataclass(frozen=True)
class TrainResult:
    """Files and figures of a finished run."""

    teacher_path: Path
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
    sign = torch.tensor([1.0, -1.0, 1.0], device=past.device)
    past, future, mask = past.clone(), future.clone(), mask.clone()
    past[flip] = past[flip][:, :, swap] * sign
    future[flip] = future[flip][:, :, swap] * sign
    mask[flip] = mask[flip][:, :, swap]
    return past, future, mask


def _tensors(w: Windows, device: str) -> tuple[torch.Tensor, ...]:
    past, future, mask = w.body_frame()
    return (torch.from_numpy(past).to(device), torch.from_numpy(future).to(device),
            torch.from_numpy(mask.astype(np.float32)).to(device))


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
        ``config.distill``); returns ``{"val": best, "epochs": n, "elapsed": s}``."""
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
        n = train_data[0].shape[0]
        swap = torch.tensor(self.config.mirror_joints, device=train_data[0].device)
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
            order = torch.randperm(n, generator=gen)
            total, seen = 0.0, 0
            bar = tqdm(range(0, n, pc.batch_size), desc=f"{phase} {epoch + 1}/{pc.epochs}",
                       leave=False, disable=not self.config.progress)
            for i in bar:
                idx = order[i:i + pc.batch_size].to(train_data[0].device)
                past, future, mask = (t[idx] for t in train_data)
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
    if state["phase"] == "student":
        checkpoint.read(Path(out) / "teacher.pt")  # the finished teacher the student needs
    return state


def train(train_windows: Windows, val_windows: Windows, out_dir: str | Path,
          config: TrainConfig = TrainConfig(), resume: bool = True,
          setup_s: float = 0.0) -> TrainResult:
    """Teacher-student training into ``out_dir`` (``teacher.pt``, ``student.pt``, ``log.csv``).

    With ``resume`` a run continues from ``out_dir/last.pt`` if one is there. ``setup_s``: time
    already spent on the run (loading the clips), taken from ``config.time_budget_s``.
    """
    if config.arch not in ARCHITECTURES:
        raise ForecasterError(f"unknown architecture {config.arch!r}; "
                              f"valid: {choices(ARCHITECTURES)}")
    if len(train_windows) == 0 or len(val_windows) == 0:
        raise ForecasterError(f"need training and validation windows, got {len(train_windows)} "
                              f"and {len(val_windows)} (clips shorter than 35 frames give none)")
    if not 0.0 <= config.distill < 1.0:
        raise ForecasterError(f"distill weight must be in [0, 1), got {config.distill}")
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
    train_data = _tensors(train_windows, config.device)
    val_data = _tensors(val_windows, config.device)
    net_config = GCNConfig.for_arch(config.arch, predict_offsets=config.predict_offsets,
                                    displacement_input=config.displacement_input)

    gen = torch.Generator().manual_seed(config.seed)

    # Teacher (skipped when a previous run already finished it).
    if state is not None and state["phase"] == "student":
        best = checkpoint.read(out / "teacher.pt")
        teacher = {"val": best["val"], "epochs": int(state["teacher_epochs"]),
                   "elapsed": float(state["teacher_elapsed"])}
    else:
        torch.manual_seed(config.seed)
        net = GCNForecasterNet(net_config).to(config.device)
        _restore(net, gen, state)
        budget = None if config.time_budget_s is None else max(
            config.time_budget_s - (time.perf_counter() - wall_start), 0.0) * config.teacher_share
        teacher = run.fit("teacher", net, config.teacher, train_data, val_data, budget, state, gen)
        state = None
    overhead = time.perf_counter() - wall_start - teacher["elapsed"]  # setup (this process)
    run.carry = {"teacher_elapsed": teacher["elapsed"], "teacher_epochs": teacher["epochs"]}

    # Student: fresh weights, masks from the best teacher, fixed.
    torch.manual_seed(config.seed + 1)
    net = GCNForecasterNet(net_config).to(config.device)
    teacher_net = checkpoint.load_net(out / "teacher.pt", expect_layout=None).to(config.device)
    masks = teacher_masks(teacher_net, config.mask_threshold)
    net.set_masks([(t.to(config.device), s.to(config.device)) for t, s in masks])
    resume_student = state if state is not None and "optimizer" in state else None
    _restore(net, gen, resume_student)
    budget = None if config.time_budget_s is None else max(
        config.time_budget_s - teacher["elapsed"] - max(overhead, 0.0), 0.0)
    if resume_student is None:  # mark the teacher as done before the first student epoch
        checkpoint.save(run.last_path, net, {"phase": "student", "train_config": config.to_dict(),
                                             **run.carry})
    student = run.fit("student", net, config.student, train_data, val_data, budget,
                      resume_student, gen, teacher_net.eval() if config.distill > 0 else None)
    if not (out / "student.pt").exists():
        raise ForecasterError("the student never finished an epoch (time budget too small?)")
    final = checkpoint.load_net(out / "student.pt", expect_layout=None)
    return TrainResult(out / "teacher.pt", out / "student.pt", run.log_path, teacher["val"],
                       student["val"], teacher["epochs"], student["epochs"],
                       time.perf_counter() - wall_start, count_parameters(final),
                       count_nonzero(final))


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
    tw = make_windows(load_motions(train_specs), stride=stride)
    vw = make_windows(load_motions(val_specs), stride=1)
    (Path(out_dir)).mkdir(parents=True, exist_ok=True)
    (Path(out_dir) / "data.json").write_text(json.dumps(
        {"train": train_specs, "val": val_specs, "train_windows": len(tw),
         "val_windows": len(vw), "stride": stride}, indent=2))
    return train(tw, vw, out_dir, config, resume=resume, setup_s=time.perf_counter() - start)


def phase_config(base: PhaseConfig, **overrides) -> PhaseConfig:
    """``base`` with the non-None ``overrides``."""
    return replace(base, **{k: v for k, v in overrides.items() if v is not None})
