"""`harvest experiment multicam`: the multi-camera paper's Monte Carlo study (no rendering).

Per trial, `FRUITS` fruit centres are drawn uniformly in a box in front of n calibrated cameras
(a ring of radius `RING_M`, convergent on the box centre, 640 x 480, f = 800 px), projected,
and Gaussian pixel noise of sigma is added. Matching follows the paper (camera 0 is the
reference): a camera is matched when exactly one centroid lies within d of the epipolar line
of the reference centroid (#s_i = 1), the greatest subset of matched cameras whose candidates
are also pairwise within d of each other's epipolar lines is kept, and the fruit is localised
by minimising the summed reprojection error over the reference and that subset (DLT, then
Gauss-Newton). The same random scenes serve every d (common random numbers).

A localisation is a false positive when any of its correspondences is another fruit; a fruit
seen by the reference and at least one other camera is a false negative when it gets no
correct localisation. The matching is vectorised over trials; the processing time is that of
the project's own matcher (`vision.match.match_multi`, every camera as a reference, plus
`vision.triangulate.triangulate` per match) on `TIMED_TRIALS` trials of each configuration,
whose FP / FN rates are reported beside the vectorised ones as a cross-check.
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from sim.experiments.common import Options, Outcome, Row, format_table, parallel_map
from vision.camera import Camera, FloatArray, Rig, look_at
from vision.epipolar import fundamental

FRUITS = 10  # fruit per trial
RING_M = 0.1  # radius of the camera ring [m] (n = 2: a 200 mm horizontal baseline)
BOX_LO = np.array([-0.25, 0.8, -0.18])  # fruit box in the rig frame (+y forward, z up) [m]
BOX_HI = np.array([0.25, 1.2, 0.18])
TIMED_TRIALS = 20

FULL = {
    "cameras": (2, 3, 4, 5, 6),
    "noise_px": (0.0, 0.5, 1.0, 2.0, 3.0),
    "d_px": (0.5, 1.0, 2.0, 3.0, 5.0, 7.5, 10.0),
    "trials": 2000,
}
QUICK = {"cameras": (2, 4), "noise_px": (0.0, 2.0), "d_px": (0.5, 2.0, 10.0), "trials": 150}


def ring_rig(n: int, radius_m: float = RING_M) -> Rig:
    """n cameras on a vertical ring (x-z plane) of `radius_m`, all looking at the box centre."""
    centre = 0.5 * (BOX_LO + BOX_HI)
    cams = []
    for k in range(n):
        a = 2 * np.pi * k / n
        c = np.array([radius_m * np.cos(a), 0.0, radius_m * np.sin(a)])
        cams.append(look_at(f"cam{k}", c, centre))
    return Rig(tuple(cams))


def _project(cams: tuple[Camera, ...], X: FloatArray) -> tuple[FloatArray, npt.NDArray[np.bool_]]:
    """Pixels (n, T, m, 2) and in-image flags (n, T, m) of points X (T, m, 3)."""
    uv = np.stack([c.project(X.reshape(-1, 3)).reshape(*X.shape[:2], 2) for c in cams])
    vis = np.stack(
        [
            c.in_image(uv[i].reshape(-1, 2)).reshape(X.shape[:2])
            & (c.depth(X.reshape(-1, 3)).reshape(X.shape[:2]) > 0)
            for i, c in enumerate(cams)
        ]
    )
    return uv, vis


def _line_dist(F: FloatArray, ua: FloatArray, ub: FloatArray) -> FloatArray:
    """Distances (T, m_a, m_b) [px] of b's points to the epipolar lines of a's points."""
    ha = np.concatenate([ua, np.ones((*ua.shape[:-1], 1))], -1)
    hb = np.concatenate([ub, np.ones((*ub.shape[:-1], 1))], -1)
    lines = ha @ F.T
    lines /= np.maximum(np.linalg.norm(lines[..., :2], axis=-1, keepdims=True), 1e-300)
    return np.asarray(np.abs(np.einsum("tak,tbk->tab", lines, hb)))


def triangulate_batch(
    cams: tuple[Camera, ...], uv: FloatArray, use: npt.NDArray[np.bool_], iterations: int = 5
) -> FloatArray:
    """Points (N, 3) [m] minimising the summed squared reprojection error over the used cameras.

    The batched form of `vision.triangulate.triangulate` (DLT, then Gauss-Newton).

    Args:
        cams: The n cameras.
        uv: (N, n, 2) pixels [px].
        use: (N, n) which cameras each point uses (>= 2 per point).
        iterations: Gauss-Newton iterations.
    """
    P = np.stack([c.P / c.K[0, 0] for c in cams])  # (n, 3, 4)
    w = use[..., None].astype(np.float64)
    r0 = uv[..., 0:1] * P[None, :, 2] - P[None, :, 0]
    r1 = uv[..., 1:2] * P[None, :, 2] - P[None, :, 1]
    A = np.concatenate([r0 * w, r1 * w], axis=1)  # (N, 2n, 4)
    _, _, vt = np.linalg.svd(A)
    Xh = vt[:, -1]
    X = Xh[:, :3] / Xh[:, 3:4]
    R = np.stack([c.R for c in cams])
    t = np.stack([c.t for c in cams])
    K = np.stack([c.K for c in cams])
    for _ in range(iterations):
        Xc = np.einsum("nij,pj->pni", R, X) + t[None]
        z = np.where(np.abs(Xc[..., 2]) > 1e-9, Xc[..., 2], 1e-9)
        x, y = Xc[..., 0] / z, Xc[..., 1] / z
        fx, fy = K[None, :, 0, 0], K[None, :, 1, 1]
        res = np.stack(
            [fx * x + K[None, :, 0, 2] - uv[..., 0], fy * y + K[None, :, 1, 2] - uv[..., 1]], -1
        )
        zero = np.zeros_like(z)
        dx = np.stack([1 / z, zero, -x / z], -1) * fx[..., None]
        dy = np.stack([zero, 1 / z, -y / z], -1) * fy[..., None]
        J = np.stack([np.einsum("pnk,nkj->pnj", dx, R), np.einsum("pnk,nkj->pnj", dy, R)], 2)
        J = J * w[..., None]
        res = res * w
        Jf = J.reshape(len(X), -1, 3)
        rf = res.reshape(len(X), -1)
        JTJ = np.einsum("pki,pkj->pij", Jf, Jf) + 1e-12 * np.eye(3)
        step = -np.linalg.solve(JTJ, np.einsum("pki,pk->pi", Jf, rf)[..., None])[..., 0]
        X = X + step
    return np.asarray(X)


@dataclass(frozen=True)
class Config:
    """One (cameras, noise) group of the sweep, every d evaluated on the same scenes."""

    cameras: int
    noise_px: float
    d_px: tuple[float, ...]
    trials: int
    seed: int


def _subsets(k: int) -> list[tuple[int, ...]]:
    """Non-empty subsets of {1..k}, largest first."""
    out: list[tuple[int, ...]] = []
    for size in range(k, 0, -1):
        out += list(itertools.combinations(range(1, k + 1), size))
    return out


def evaluate(cfg: Config) -> list[Row]:
    """The Monte Carlo trials of one (cameras, noise) group: one row per d."""
    rng = np.random.default_rng(cfg.seed)
    rig = ring_rig(cfg.cameras)
    cams = rig.cameras
    n, T, m = cfg.cameras, cfg.trials, FRUITS
    X = BOX_LO + (BOX_HI - BOX_LO) * rng.random((T, m, 3))
    uv_true, vis = _project(cams, X)
    uv = uv_true + cfg.noise_px * rng.standard_normal(uv_true.shape)
    big = 1e9
    # D[(a, b)]: distance of b's fruit to a's fruit's epipolar line; invisible fruit far away
    D: dict[tuple[int, int], FloatArray] = {}
    for a, b in itertools.permutations(range(n), 2):
        dist = _line_dist(fundamental(cams[a], cams[b]), uv[a], uv[b])
        D[(a, b)] = np.where(vis[a][:, :, None] & vis[b][:, None, :], dist, big)
    ref_vis = vis[0]
    target = ref_vis & (vis[1:].sum(0) >= 1)  # seen by the reference and another camera
    subsets = _subsets(n - 1)
    rows: list[Row] = []
    ti, ji = np.meshgrid(np.arange(T), np.arange(m), indexing="ij")
    for d_px in cfg.d_px:
        d = float(d_px)
        t0 = time.perf_counter()
        matched = np.zeros((n, T, m), bool)
        cand = np.zeros((n, T, m), int)
        for i in range(1, n):
            within = D[(0, i)] <= d
            matched[i] = (within.sum(-1) == 1) & ref_vis
            cand[i] = np.argmax(within, -1)
        cand[0] = ji
        best = np.full((T, m), -1)
        best_score = np.full((T, m), -np.inf)
        for s_idx, sub in enumerate(subsets):
            ok = np.all(matched[list(sub)], axis=0)
            cost = np.zeros((T, m))
            for i in sub:
                cost += D[(0, i)][ti, ji, cand[i]]
            for a, b in itertools.combinations(sub, 2):
                dab = D[(a, b)][ti, cand[a], cand[b]]
                dba = D[(b, a)][ti, cand[b], cand[a]]
                ok &= (dab <= d) & (dba <= d)
                cost += dab + dba
            score = np.where(ok, len(sub) * 1e6 - cost, -np.inf)
            better = score > best_score
            best = np.where(better, s_idx, best)
            best_score = np.where(better, score, best_score)
        loc = best >= 0
        use = np.zeros((T, m, n), bool)
        for s_idx, sub in enumerate(subsets):
            sel = best == s_idx
            for i in (0, *sub):
                use[sel, i] = True
        correct = np.ones((T, m), bool)
        for i in range(1, n):
            correct &= ~use[..., i] | (cand[i] == ji)
        tt, jj = np.nonzero(loc)
        err_mm = np.zeros(0)
        if len(tt):
            pix = np.stack([uv[i][tt, cand[i][tt, jj]] for i in range(n)], 1)  # (N, n, 2)
            Xh = triangulate_batch(cams, pix, use[tt, jj])
            good = correct[tt, jj]
            err_mm = np.linalg.norm(Xh[good] - X[tt[good], jj[good]], axis=1) * 1e3
        elapsed = time.perf_counter() - t0
        n_loc = int(loc.sum())
        fp = int((loc & ~correct).sum())
        tp = int((loc & correct & target).sum())
        n_target = int(target.sum())
        proj = _project_matcher(rig, uv, vis, X, d, min(TIMED_TRIALS, T))
        rows.append(
            {
                "cameras": n,
                "d_px": d,
                "noise_px": cfg.noise_px,
                "trials": T,
                "fruits_per_trial": m,
                "targets": n_target,
                "localised": n_loc,
                "false_positive_rate": fp / max(1, n_loc),
                "false_negative_rate": (n_target - tp) / max(1, n_target),
                "mean_error_mm": float(err_mm.mean()) if len(err_mm) else float("nan"),
                # cameras (reference included) of each correct localisation
                "mean_cameras_used": float(use[loc & correct].sum(-1).mean())
                if (loc & correct).any()
                else float("nan"),
                "time_ms": proj["time_ms"],
                "vectorised_time_ms": 1e3 * elapsed / T,
                "matcher_false_positive_rate": proj["fp_rate"],
                "matcher_false_negative_rate": proj["fn_rate"],
            }
        )
    return rows


def _project_matcher(
    rig: Rig, uv: FloatArray, vis: npt.NDArray[np.bool_], X: FloatArray, d: float, trials: int
) -> dict[str, float]:
    """Time and FP / FN of vision.match.match_multi + triangulate on the first `trials` trials."""
    from vision.match import DepthRange, MultiMatchParams, match_multi
    from vision.segment import Region, Segmentation
    from vision.triangulate import triangulate

    params = MultiMatchParams(d_px=d, d_radius_frac=0.0, depth=DepthRange(0.2, 3.0))
    fg = np.zeros((1, 1), np.uint8)
    one = np.ones((1, 1), bool)
    n = len(rig)
    fp = n_loc = fn = n_target = 0
    elapsed = 0.0
    for t in range(trials):
        ids = [np.nonzero(vis[c, t])[0] for c in range(n)]
        segs = [
            Segmentation(
                tuple(Region(uv[c, t, j], (0, 0, 1, 1), 1, one, 0.0) for j in ids[c]),
                fg,
            )
            for c in range(n)
        ]
        t0 = time.perf_counter()
        matches = match_multi(rig, segs, None, params)
        for mt in matches:
            triangulate([rig[c] for c in mt.cameras], mt.pixels)
        elapsed += time.perf_counter() - t0
        found: set[int] = set()
        for mt in matches:
            fruit = {int(ids[c][r]) for c, r in zip(mt.cameras, mt.regions, strict=True)}
            n_loc += 1
            if len(fruit) == 1:
                found |= fruit
            else:
                fp += 1
        seen = np.nonzero(vis[:, t].sum(0) >= 2)[0]
        n_target += len(seen)
        fn += sum(1 for j in seen if int(j) not in found)
    return {
        "time_ms": 1e3 * elapsed / max(1, trials),
        "fp_rate": fp / max(1, n_loc),
        "fn_rate": fn / max(1, n_target),
    }


def run(options: Options) -> Outcome:
    """Sweep cameras x noise x d; thousands of trials per configuration (full mode)."""
    design: dict[str, Any] = QUICK if options.quick else FULL
    trials = int(options.reps or design["trials"])
    cfgs = [
        Config(n, s, tuple(design["d_px"]), trials, seed=1000 * n + int(10 * s))
        for n in design["cameras"]
        for s in design["noise_px"]
    ]
    groups = parallel_map(evaluate, cfgs, options.workers, "multicam configs", options.progress)
    rows = tuple(r for g in groups for r in g)
    doc = {
        "experiment": "multicam",
        "design": {
            "cameras": list(design["cameras"]),
            "noise_px": list(design["noise_px"]),
            "d_px": list(design["d_px"]),
            "trials": trials,
            "fruits_per_trial": FRUITS,
            "ring_radius_m": RING_M,
            "fruit_box_m": [BOX_LO.tolist(), BOX_HI.tolist()],
            "image": [640, 480],
            "f_px": 800.0,
        },
        "configs": list(rows),
    }
    table = format_table(
        rows,
        [
            ("cameras", "n", "d"),
            ("noise_px", "noise px", ".1f"),
            ("d_px", "d px", ".1f"),
            ("trials", "trials", "d"),
            ("false_positive_rate", "FP rate", ".3f"),
            ("false_negative_rate", "FN rate", ".3f"),
            ("mean_error_mm", "err mm", ".2f"),
            ("mean_cameras_used", "cams used", ".2f"),
            ("time_ms", "ms/set", ".2f"),
            ("matcher_false_positive_rate", "FP match_multi", ".3f"),
            ("matcher_false_negative_rate", "FN match_multi", ".3f"),
        ],
    )
    return Outcome("multicam", doc, rows, table)


def plot(outcome: Outcome, path: Any) -> None:
    """FP, FN, error and time against d (at noise 1 px or nearest) and against noise (d = 3)."""
    from sim.experiments.common import new_figure, save_figure

    rows = list(outcome.rows)
    noises = sorted({r["noise_px"] for r in rows})
    ds = sorted({r["d_px"] for r in rows})
    ns = sorted({r["cameras"] for r in rows})
    s_fix = min(noises, key=lambda s: abs(s - 1.0))
    d_fix = min(ds, key=lambda d: abs(d - 3.0))
    keys = [
        ("false_positive_rate", "false-positive rate"),
        ("false_negative_rate", "false-negative rate"),
        ("mean_error_mm", "mean error [mm]"),
        ("time_ms", "match_multi time [ms / image set]"),
    ]
    fig, axes = new_figure(4, 4.0, 3.3)
    fig2, axes2 = new_figure(4, 4.0, 3.3)
    for ax, ax2, (k, label) in zip(axes, axes2, keys, strict=True):
        for n in ns:
            sel = sorted(
                (r for r in rows if r["cameras"] == n and r["noise_px"] == s_fix),
                key=lambda r: r["d_px"],
            )
            ax.plot([r["d_px"] for r in sel], [r[k] for r in sel], "o-", label=f"n = {n}")
            sel2 = sorted(
                (r for r in rows if r["cameras"] == n and r["d_px"] == d_fix),
                key=lambda r: r["noise_px"],
            )
            ax2.plot([r["noise_px"] for r in sel2], [r[k] for r in sel2], "o-", label=f"n = {n}")
        ax.set_xlabel("tolerance d [px]")
        ax.set_ylabel(label)
        ax.set_title(f"noise {s_fix:g} px")
        ax2.set_xlabel("pixel noise sigma [px]")
        ax2.set_ylabel(label)
        ax2.set_title(f"d = {d_fix:g} px")
    axes[0].legend(fontsize=8)
    axes2[0].legend(fontsize=8)
    # one PNG: the two figures stacked
    import matplotlib.pyplot as plt

    save_figure(fig2, path.with_name(path.stem + "_noise.png"))
    save_figure(fig, path)
    plt.close("all")
