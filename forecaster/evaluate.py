"""MPJPE of forecasters side by side, per clip (or action) and per source, as the paper reports it.

MPJPE at a forecast frame is the mean Euclidean joint error in millimetres over every window and
recorded joint of a group; 400 ms is output frame index 9 and 1000 ms index 24 (25 fps), and
``mpjpe_mean`` averages the 25 frames (the training loss).
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from forecaster.data import Windows
from forecaster.errors import ForecasterError, choices

INDEX_400MS = 9
INDEX_1000MS = 24
MM = 1000.0
#: Label of the rows that pool every clip of a source.
ALL = "ALL"
#: Models the per-source summary divides by (when they were evaluated).
BASELINES = ("zero_velocity", "const_velocity")
HORIZONS_MS = (400, 1000)
GROUPINGS = ("clip", "action")


@dataclass(frozen=True)
class EvalRow:
    """One model on one group of windows (errors in millimetres)."""

    model: str
    source: str
    clip: str
    windows: int
    mpjpe_400ms: float
    mpjpe_1000ms: float
    mpjpe_mean: float


@dataclass(frozen=True)
class EvalReport:
    """Every row, the per-joint errors at 1 s and the models' sizes."""

    rows: tuple[EvalRow, ...]
    per_joint_1000ms: dict[str, list[float]]
    """model -> (V,) MPJPE at 1000 ms over all windows, NaN for joints never recorded."""
    models: tuple[dict, ...]
    """``{"model", "parameters", "nonzero"}`` per model."""

    def per_source(self) -> list[dict]:
        """Per model, source and horizon (400 / 1000 ms): MPJPE (mm) and its ratio to each
        baseline of :data:`BASELINES` on the same windows (below 1: better than it)."""
        out = []
        sources = sorted({r.source for r in self.rows})
        models = list(dict.fromkeys(r.model for r in self.rows))
        for source in sources:
            for model in models:
                row = self.row(model, source)
                for ms in HORIZONS_MS:
                    value = getattr(row, f"mpjpe_{ms}ms")
                    entry = {"model": model, "source": source, "horizon_ms": ms,
                             "windows": row.windows, "mpjpe_mm": value}
                    for base in BASELINES:
                        if base in models:
                            ref = getattr(self.row(base, source), f"mpjpe_{ms}ms")
                            entry[f"ratio_to_{base}"] = value / ref if ref > 0 else None
                    out.append(entry)
        return out

    def to_json(self) -> dict:
        return {"results": [asdict(r) for r in self.rows], "per_source": self.per_source(),
                "models": list(self.models),
                "per_joint_1000ms": {k: [None if np.isnan(x) else x for x in v]
                                     for k, v in self.per_joint_1000ms.items()}}

    def row(self, model: str, source: str, clip: str = ALL) -> EvalRow:
        for r in self.rows:
            if (r.model, r.source, r.clip) == (model, source, clip):
                return r
        raise KeyError((model, source, clip))


def _predict(model, past: np.ndarray, chunk: int) -> np.ndarray:
    past = past.view()  # the windows are shared by every model: none may edit them
    past.setflags(write=False)
    return np.concatenate([np.asarray(model.predict(past[i:i + chunk]))
                           for i in range(0, len(past), chunk)])


def _group_sums(values: np.ndarray, groups: np.ndarray, n: int) -> np.ndarray:
    out = np.zeros((n,) + values.shape[1:])
    np.add.at(out, groups, values)
    return out


def model_size(model) -> dict:
    """Parameter and non-zero counts of a forecaster (0 for the baselines)."""
    net = getattr(model, "net", None)
    if net is None:
        return {"parameters": int(getattr(model, "parameters", 0)),
                "nonzero": int(getattr(model, "nonzero", 0))}
    from forecaster.models import count_nonzero, count_parameters

    return {"parameters": count_parameters(net), "nonzero": count_nonzero(net)}


def evaluate(models: Mapping[str, object], windows: Windows, group: str = "clip",
             chunk: int = 4096, stale: np.ndarray | None = None) -> EvalReport:
    """MPJPE of every model on ``windows``, grouped by clip (or action) within each source.
    ``stale`` ``(N,)``: frames each window's newest observed frame is old (its last frames
    were lost, :func:`hrc_env.sensor.restore_lost`); its forecasts are read that far ahead,
    as the shield reads them."""
    if group not in GROUPINGS:
        raise ForecasterError(f"unknown grouping {group!r}; valid: {choices(GROUPINGS)}")
    if len(windows) == 0:
        raise ForecasterError("no evaluation windows (clips shorter than 35 frames give none)")
    labels = [(c.label, c.name if group == "clip" else (c.action or c.name)) for c in windows.clips]
    keys = sorted(set(labels) | {(s, ALL) for s, _ in labels})
    key_index = {k: i for i, k in enumerate(keys)}
    clip_group = np.array([key_index[lab] for lab in labels])[windows.clip]
    source_group = np.array([key_index[(s, ALL)] for s, _ in labels])[windows.clip]
    mask = windows.mask.astype(np.float64)
    counts_tf = _group_sums(mask.sum(axis=2), clip_group, len(keys)) + \
        _group_sums(mask.sum(axis=2), source_group, len(keys))
    n_windows = np.bincount(clip_group, minlength=len(keys)) + \
        np.bincount(source_group, minlength=len(keys))
    rows, per_joint, sizes = [], {}, []
    for name, model in models.items():
        pred = _predict(model, windows.past, chunk)
        if stale is not None and np.any(stale):
            from hrc_env.sensor import read_ahead

            pred = read_ahead(pred, stale)
        if pred.shape != windows.future.shape:
            raise ForecasterError(f"model {name!r} returned {pred.shape}, expected "
                                  f"{windows.future.shape}")
        err = np.linalg.norm(pred - windows.future, axis=-1) * mask * MM  # (N, T, V)
        per_frame = err.sum(axis=2)
        sums = _group_sums(per_frame, clip_group, len(keys)) + \
            _group_sums(per_frame, source_group, len(keys))
        mpjpe = sums / np.maximum(counts_tf, 1)
        for (source, clip), k in key_index.items():
            rows.append(EvalRow(name, source, clip, int(n_windows[k]),
                                float(mpjpe[k, INDEX_400MS]), float(mpjpe[k, INDEX_1000MS]),
                                float(mpjpe[k].mean())))
        joint_count = mask[:, INDEX_1000MS].sum(axis=0)
        with np.errstate(invalid="ignore", divide="ignore"):
            per_joint[name] = list(np.where(joint_count > 0, err[:, INDEX_1000MS].sum(axis=0)
                                            / joint_count, np.nan))
        sizes.append({"model": name, **model_size(model)})
    return EvalReport(tuple(rows), per_joint, tuple(sizes))


def format_table(report: EvalReport) -> str:
    """Per source: one line per clip, each model's MPJPE at 400 ms / 1000 ms (mm)."""
    models = list(dict.fromkeys(r.model for r in report.rows))
    lines = []
    sources = sorted({r.source for r in report.rows})
    header = f"{'clip':<34}{'windows':>8}" + "".join(f"{m[:20]:>22}" for m in models)
    for source in sources:
        lines.append(f"source: {source}   (MPJPE mm, 400 ms / 1000 ms)")
        lines.append(header)
        clips = sorted({r.clip for r in report.rows if r.source == source} - {ALL}) + [ALL]
        for clip in clips:
            cells = [report.row(m, source, clip) for m in models]
            lines.append(f"{clip[:33]:<34}{cells[0].windows:>8}" + "".join(
                f"{f'{c.mpjpe_400ms:.1f} / {c.mpjpe_1000ms:.1f}':>22}" for c in cells))
        lines.append("")
    lines.append("per source: MPJPE mm (x zero velocity, x constant velocity)")
    lines.append(f"{'source':<16}{'model':<18}" + "".join(f"{f'{ms} ms':>26}"
                                                        for ms in HORIZONS_MS))
    entries = report.per_source()
    for source in sources:
        for model in models:
            cells = []
            for ms in HORIZONS_MS:
                e = next(x for x in entries if (x["model"], x["source"], x["horizon_ms"]) ==
                         (model, source, ms))
                ratios = [e.get(f"ratio_to_{b}") for b in BASELINES]
                tail = " ".join("-" if r is None else f"{r:.2f}" for r in ratios)
                cells.append(f"{e['mpjpe_mm']:.1f} ({tail})")
            lines.append(f"{source[:15]:<16}{model[:17]:<18}" + "".join(f"{c:>26}"
                                                                      for c in cells))
    lines.append("")
    for s in report.models:
        lines.append(f"{s['model']}: {s['parameters']} parameters, {s['nonzero']} non-zero")
    return "\n".join(lines)


def plot_per_joint(report: EvalReport, path: str | Path,
                   joint_names: Sequence[str] | None = None) -> Path:
    """Bar chart of each model's per-joint MPJPE at 1000 ms (PNG, headless)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    models = list(report.per_joint_1000ms)
    n_joints = len(next(iter(report.per_joint_1000ms.values())))
    names = list(joint_names) if joint_names is not None else [str(i) for i in range(n_joints)]
    fig, ax = plt.subplots(figsize=(10, 4))
    width = 0.8 / max(len(models), 1)
    x = np.arange(n_joints)
    for i, m in enumerate(models):
        ax.bar(x + i * width, np.asarray(report.per_joint_1000ms[m], dtype=float), width, label=m)
    ax.set_xticks(x + 0.4 - width / 2, names, rotation=45, ha="right")
    ax.set_ylabel("MPJPE at 1000 ms (mm)")
    ax.set_title("Per-joint forecast error (joints never recorded are left out)")
    ax.legend()
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def write_json(report: EvalReport, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(report.to_json(), indent=2))
    return path
