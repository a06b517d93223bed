"""The folded graph forecaster as one compiled function (numba): world poses in, world forecast
out, with no Python between the layers.

At batch 1 a forecast is a few small matrix products. ONNX Runtime spends about as long
dispatching its ~57 nodes as computing them; here the whole network is one call:
- the graph mixing runs over the *nonzero* entries of the masked ``T`` and ``A`` only (the
  student keeps 4-50 % of them, and its last two layers none), each entry one
  multiply-add over the channels;
- the channel mixing and the decoder's convolutions are BLAS matrix products (im2col for the
  3x3 convolutions);
- BatchNorm scale and shift, ReLU6, residuals and PReLU are fused into loops over the result.

numba's matrix products call scipy's BLAS. Building a :class:`CompiledGCN` sets that library to
one thread (:func:`one_blas_thread`): the products are too small to gain from threads, and
OpenBLAS threads that spin between calls take the cores of processes running beside this one
(eval workers, vector-env shards), which made side-by-side episodes several times slower.

The arithmetic is :func:`forecaster.export.run_numpy`'s (float32 features, float64 body frame),
so the outputs agree with it and with eager torch to float32 rounding
(``tests/test_forecaster_export.py``).
"""

from __future__ import annotations

import os

import numba
import numpy as np

from forecaster.errors import ForecasterError
from forecaster.layout import left_weights, velocity_anchor


def one_blas_thread() -> list[str]:
    """Set the BLAS library that numba calls (scipy's) to one thread in this process; where that
    library cannot be told apart (a BLAS shared by numpy and scipy), every loaded BLAS library.
    Returns the files of the libraries changed."""
    import scipy
    import scipy.linalg.cython_blas  # noqa: F401  loads the library numba calls
    from threadpoolctl import ThreadpoolController

    blas = [lib for lib in ThreadpoolController().lib_controllers if lib.user_api == "blas"]
    scipy_dir = os.path.dirname(os.path.dirname(os.path.abspath(scipy.__file__)))
    own = [lib for lib in blas if os.path.basename(os.path.dirname(lib.filepath)) == "scipy.libs"
           and os.path.dirname(os.path.dirname(lib.filepath)) == scipy_dir]
    for lib in own or blas:
        if lib.num_threads != 1:
            lib.set_num_threads(1)
    return [lib.filepath for lib in own or blas]


class CompiledGCN:
    """The arrays of a :class:`forecaster.export.FoldedGCN` packed for :func:`_forward`:
    per layer, the graph mixing as sparse ``(out row, in row, value)`` entries over the
    ``(T V)`` feature rows, and the dense parts as flat float32 arrays with offsets."""

    def __init__(self, folded) -> None:
        one_blas_thread()
        lay = folded.layout
        t, v = lay.input_frames, lay.num_joints
        rows_t, rows_s = [], []
        empty = (np.zeros(0, int),) * 2 + (np.zeros(0, np.float32),)
        flat = {k: [] for k in ("scale", "shift", "mix", "mix_bias", "res", "res_bias")}
        starts = {k: [0] for k in flat}
        cins, couts, has_scale, has_res, slopes = [], [], [], [], []
        for blk in folded.blocks:
            c_in, c_out = blk.mix.shape
            if blk.graph_is_zero:  # empty stages: the branch is constant (see _forward)
                rows_t.append(empty)
                rows_s.append(empty)
            else:
                # temporal: Y[(t, v)] += temporal[v, t, q] X[(q, v)]
                vv, tt, qq = np.nonzero(blk.temporal)
                rows_t.append(((tt * v + vv), (qq * v + vv), blk.temporal[vv, tt, qq]))
                # spatial: Z[(q, w)] += spatial[q, w, u] Y[(q, u)]
                qq, ww, uu = np.nonzero(blk.spatial)
                rows_s.append(((qq * v + ww), (qq * v + uu), blk.spatial[qq, ww, uu]))
            cins.append(c_in)
            couts.append(c_out)
            has_scale.append(blk.scale is not None)
            has_res.append(blk.residual is not None)
            slopes.append(blk.prelu)
            parts = {"scale": blk.scale if blk.scale is not None else np.zeros(c_in),
                     "shift": blk.shift if blk.shift is not None else np.zeros(c_in),
                     "mix": blk.mix, "mix_bias": blk.mix_bias,
                     "res": blk.residual if blk.residual is not None else np.zeros(0),
                     "res_bias": blk.residual_bias if blk.residual is not None else np.zeros(0)}
            for k, a in parts.items():
                flat[k].append(np.asarray(a, np.float32).ravel())
                starts[k].append(starts[k][-1] + flat[k][-1].size)
        entries = [e for pair in zip(rows_t, rows_s) for e in pair]  # layer L: 2L, 2L + 1
        self.e_ptr = np.concatenate([[0], np.cumsum([len(e[0]) for e in entries])]).astype(
            np.int64)
        self.e_out = np.concatenate([e[0] for e in entries]).astype(np.int64)
        self.e_in = np.concatenate([e[1] for e in entries]).astype(np.int64)
        self.e_val = np.concatenate([e[2] for e in entries]).astype(np.float32)
        self.cins, self.couts = np.asarray(cins, np.int64), np.asarray(couts, np.int64)
        self.has_scale, self.has_res = np.asarray(has_scale), np.asarray(has_res)
        self.slopes = np.asarray(slopes, np.float32)
        for k in flat:
            setattr(self, k, np.concatenate(flat[k]))
            setattr(self, k + "_ptr", np.asarray(starts[k], np.int64))
        dec = folded.decoder
        self.d_ci = np.asarray([w.shape[1] for w, _, _ in dec], np.int64)
        self.d_co = np.asarray([w.shape[0] for w, _, _ in dec], np.int64)
        self.d_k = int(dec[0][0].shape[-1])
        if any(w.shape[-1] != self.d_k or w.shape[-2] != self.d_k for w, _, _ in dec):
            raise ForecasterError("the compiled decoder expects one square kernel size, got "
                                  f"{[tuple(w.shape[-2:]) for w, _, _ in dec]}")
        # (ky, kx, in, out): row (ky k + kx) C_in + i of the im2col product
        self.d_w = np.concatenate([w.transpose(2, 3, 1, 0).reshape(-1) for w, _, _ in dec]).astype(
            np.float32)
        self.d_w_ptr = np.concatenate([[0], np.cumsum([w.size for w, _, _ in dec])]).astype(
            np.int64)
        self.d_b = np.concatenate([b for _, b, _ in dec]).astype(np.float32)
        self.d_b_ptr = np.concatenate([[0], np.cumsum(self.d_co)]).astype(np.int64)
        self.d_slopes = np.asarray([s for _, _, s in dec], np.float32)
        keep, slope = velocity_anchor(lay, folded.velocity_anchor_s)
        self.keep, self.slope = keep.astype(np.float64), slope.astype(np.float64)
        self.anchored = folded.velocity_anchor_s > 0
        self.left = np.asarray(left_weights(lay), np.float64)
        self.shape = (t, v, lay.output_frames, lay.pelvis)
        self.flags = (bool(folded.displacement_input), bool(folded.predict_offsets))
        self.unit = float(folded.unit_scale)

    def __setstate__(self, state: dict) -> None:  # unpickled in a worker: limit its BLAS too
        self.__dict__.update(state)
        one_blas_thread()

    def predict(self, past: np.ndarray) -> np.ndarray:
        """``(B, T_in, V, 3)`` world poses (float64, checked by the caller) -> ``(B, T_out, V,
        3)`` world forecast (float64)."""
        t, v, t_out, pelvis = self.shape
        out = np.empty((past.shape[0], t_out, v, 3))
        _forward(np.ascontiguousarray(past, dtype=np.float64), out, pelvis, self.left,
                 self.flags[0], self.flags[1], self.unit, self.anchored, self.keep, self.slope,
                 self.e_ptr, self.e_out, self.e_in, self.e_val, self.cins, self.couts,
                 self.has_scale, self.scale, self.shift, self.scale_ptr, self.mix,
                 self.mix_ptr, self.mix_bias, self.mix_bias_ptr, self.has_res, self.res,
                 self.res_ptr, self.res_bias, self.res_bias_ptr, self.slopes,
                 self.d_ci, self.d_co, self.d_k, self.d_w, self.d_w_ptr, self.d_b,
                 self.d_b_ptr, self.d_slopes)
        return out


@numba.njit(cache=True, nogil=True)
def _forward(past, out, pelvis, left_w, disp, offsets, unit, anchored, keep, aslope,
             e_ptr, e_out, e_in, e_val, cins, couts, has_scale, scale, shift, s_ptr, mix,
             m_ptr, mix_bias, mb_ptr, has_res, res, r_ptr, res_bias, rb_ptr, slopes,
             d_ci, d_co, k, d_w, d_w_ptr, d_b, d_b_ptr, d_slopes):  # pragma: no cover
    n, t, v, _ = past.shape
    t_out = out.shape[1]
    p = t * v
    pad = k // 2
    width = 3 * v
    for b in range(n):
        # Body frame of the last observed pose (forecaster.layout.body_frame).
        lx, ly = 0.0, 0.0
        for j in range(v):
            lx += left_w[j] * past[b, t - 1, j, 0]
            ly += left_w[j] * past[b, t - 1, j, 1]
        norm = np.hypot(lx, ly)
        if norm > 1e-9:
            lx, ly = lx / norm, ly / norm
        else:
            lx, ly = 0.0, 1.0
        rot = np.zeros((3, 3))
        rot[0, 0] = rot[1, 1] = ly
        rot[1, 0] = -lx
        rot[0, 1] = lx
        rot[2, 2] = 1.0
        o0, o1, o2 = past[b, t - 1, pelvis, 0], past[b, t - 1, pelvis, 1], past[b, t - 1, pelvis, 2]
        body = np.empty((t, v, 3), np.float32)
        for i in range(t):
            for j in range(v):
                d0 = past[b, i, j, 0] - o0
                d1 = past[b, i, j, 1] - o1
                d2 = past[b, i, j, 2] - o2
                for c in range(3):
                    body[i, j, c] = d0 * rot[0, c] + d1 * rot[1, c] + d2 * rot[2, c]
        x = np.empty((p, 3), np.float32)
        for i in range(t):
            for j in range(v):
                for c in range(3):
                    val = body[i, j, c]
                    if disp and i < t - 1:
                        val = val - body[t - 1, j, c]
                    x[i * v + j, c] = val * np.float32(unit)
        # Encoder layers, features (T V, C).
        for L in range(cins.shape[0]):
            c_in, c_out = cins[L], couts[L]
            mixm = mix[m_ptr[L]:m_ptr[L + 1]].reshape(c_in, c_out)
            mb = mix_bias[mb_ptr[L]:mb_ptr[L + 1]]
            sc, sh = scale[s_ptr[L]:s_ptr[L + 1]], shift[s_ptr[L]:s_ptr[L + 1]]
            a0, a1, a2 = e_ptr[2 * L], e_ptr[2 * L + 1], e_ptr[2 * L + 2]
            if a1 == a0 or a2 == a1:  # an empty graph: the channel branch is one constant row
                h = np.zeros((1, c_in), np.float32)
                if has_scale[L]:
                    for c in range(c_in):
                        h[0, c] = min(max(sh[c], np.float32(0.0)), np.float32(6.0))
                const = np.dot(h, mixm)[0] + mb
                y = np.empty((p, c_out), np.float32)
                for r in range(p):
                    for c in range(c_out):
                        y[r, c] = const[c]
            else:
                g1 = np.zeros((p, c_in), np.float32)
                for e in range(a0, a1):
                    w, dst, src = e_val[e], e_out[e], e_in[e]
                    for c in range(c_in):
                        g1[dst, c] += w * x[src, c]
                g2 = np.zeros((p, c_in), np.float32)
                for e in range(a1, a2):
                    w, dst, src = e_val[e], e_out[e], e_in[e]
                    for c in range(c_in):
                        g2[dst, c] += w * g1[src, c]
                if has_scale[L]:
                    for r in range(p):
                        for c in range(c_in):
                            u = g2[r, c] * sc[c] + sh[c]
                            g2[r, c] = min(max(u, np.float32(0.0)), np.float32(6.0))
                y = np.dot(g2, mixm)
                for r in range(p):
                    for c in range(c_out):
                        y[r, c] += mb[c]
            s = slopes[L]
            if has_res[L]:
                rr = np.dot(x, res[r_ptr[L]:r_ptr[L + 1]].reshape(c_in, c_out))
                rb = res_bias[rb_ptr[L]:rb_ptr[L + 1]]
                for r in range(p):
                    for c in range(c_out):
                        u = y[r, c] + rr[r, c] + rb[c]
                        y[r, c] = u if u >= 0 else u * s
            else:
                for r in range(p):
                    for c in range(c_out):
                        u = y[r, c] + x[r, c]
                        y[r, c] = u if u >= 0 else u * s
            x = y
        # Decoder: frames as channels over the (xyz, joint) image, 'same' k x k convolutions,
        # as (positions, channels) im2col rows times the (taps channels, out) weights.
        img = np.empty((width, t), np.float32)
        for i in range(t):
            for j in range(v):
                for c in range(3):
                    img[c * v + j, i] = x[i * v + j, c]
        for L in range(d_ci.shape[0]):
            c_in = d_ci[L]
            cols = np.zeros((width, k * k * c_in), np.float32)
            for hrow in range(3):
                for j in range(v):
                    q = hrow * v + j
                    for ky in range(k):
                        src_row = hrow + ky - pad
                        if src_row < 0 or src_row >= 3:
                            continue
                        for kx in range(k):
                            src = j + kx - pad
                            if src < 0 or src >= v:
                                continue
                            tap = (ky * k + kx) * c_in
                            s_q = src_row * v + src
                            for i in range(c_in):
                                cols[q, tap + i] = img[s_q, i]
            y = np.dot(cols, d_w[d_w_ptr[L]:d_w_ptr[L + 1]].reshape(k * k * c_in, d_co[L]))
            bias, s = d_b[d_b_ptr[L]:d_b_ptr[L + 1]], d_slopes[L]
            for q in range(width):
                for o in range(y.shape[1]):
                    u = y[q, o] + bias[o]
                    y[q, o] = u if u >= 0 else u * s
            if L > 0:
                for q in range(width):
                    for o in range(y.shape[1]):
                        y[q, o] += img[q, o]
            img = y
        # Back to metres, offsets, anchor, world frame.
        fb = np.empty(3)
        for i in range(t_out):
            for j in range(v):
                for c in range(3):
                    val = np.float64(img[c * v + j, i] * np.float32(1.0 / unit))
                    last = np.float64(body[t - 1, j, c])
                    if offsets:
                        val += last
                    if anchored:
                        prev = np.float64(body[t - 2, j, c])
                        val = keep[i] * val + (1.0 - keep[i]) * last + aslope[i] * (last - prev)
                    fb[c] = val
                out[b, i, j, 0] = rot[0, 0] * fb[0] + rot[0, 1] * fb[1] + rot[0, 2] * fb[2] + o0
                out[b, i, j, 1] = rot[1, 0] * fb[0] + rot[1, 1] * fb[1] + rot[1, 2] * fb[2] + o1
                out[b, i, j, 2] = rot[2, 0] * fb[0] + rot[2, 1] * fb[1] + rot[2, 2] * fb[2] + o2
