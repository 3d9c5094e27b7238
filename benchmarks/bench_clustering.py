"""Benchmark of the hierarchical binary clustering at 1e3 to 1e6 poses.

For N = 1,000, 10,000, 100,000 and 1,000,000 feature vectors (Table 2, 28-D) of
two kinds of synthetic poses,

* ``random``: every limb part turned by an independent uniform angle (no
  consistent majority), and
* ``structured``: 60 % noisy copies of a standing pose and 40 % outliers made of
  four other poses with random extra turns,

it prints the time of one clustering run (default ``silhouette="auto"``: exact up
to 10,000 poses, sampled above), its peak memory (tracemalloc peak of the run,
and the process's peak RSS, with "base" its RSS after loading the features;
every run is a fresh subprocess so peaks do not leak between runs), and, where
the exact silhouette also runs (N <= 10,000), the difference between the exact
and the sampled silhouettes on the same k-means splits and the ratio of their
times (of whole runs, which may differ in their number of levels).

Last, the whole consensus step (:func:`humanoid_pose.consensus.find.find_consensus`:
mirror alignment, left/right labels, the hierarchy, the consensus set, the
approximate poses) on (N, 14, 2) keypoints shaped like search results: 55 % a
tree pose (half of it mirrored, 10 % of it with left/right labels swapped), 27 %
other postures with random turns, 18 % random limbs; its time, peak memory,
purity and recall, and the target of issue 12 at N = 1,000,000 (< 60 s, < 8 GB)
with PASS / FAIL.

Usage::

    python benchmarks/bench_clustering.py           # all sizes (several minutes)
    python benchmarks/bench_clustering.py --quick   # skip 1,000,000
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np
from scipy.spatial.distance import cdist

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from humanoid_pose.consensus.clustering import binary_silhouette_clustering  # noqa: E402
from humanoid_pose.consensus.find import find_consensus, purity_recall  # noqa: E402
from humanoid_pose.skeleton import (  # noqa: E402
    KEYPOINT_INDEX,
    MIRROR_PERMUTATION,
    PART_INDEX,
    PARTS,
    feature_vector,
    mirror,
    normalize,
)

SIZES = (1_000, 10_000, 100_000, 1_000_000)
KINDS = ("random", "structured")
EXACT_UP_TO = 10_000  # Exact silhouette is O(N^2): ~1e10 distances at 1e5 is too slow here.
# (sample_size, reference_size) of the sampled runs compared with the exact one:
# the default (a_i, b_i exact at N <= 20,000) and a small one (a_i, b_i estimated).
COMPARE_SAMPLES = ((1000, 20_000), (200, 2_000))
GEN_CHUNK = 100_000  # Poses generated per chunk, to bound generation memory.

# A frontal standing pose in [px], y down (the same as tests/utils.py).
STANDING = np.array(
    [
        [50, 5], [50, 25], [62, 28], [38, 28], [65, 55], [35, 55], [66, 80],
        [34, 80], [58, 90], [42, 90], [59, 130], [41, 130], [60, 170], [40, 170],
    ],
    dtype=float,
)  # fmt: skip
LIMBS = [p.name for p in PARTS if p.parent is not None]


def _descendants(part_name: str) -> list[int]:
    part = PARTS[PART_INDEX[part_name]]
    out = [KEYPOINT_INDEX[part.distal]]
    for q in PARTS:
        if q.parent == part_name:
            out += _descendants(q.name)
    return sorted(set(out))


def posed(base: np.ndarray, turns: np.ndarray) -> np.ndarray:
    """Poses (N, 14, 2): ``base`` (14, 2) or (N, 14, 2) with limb ``turns`` (N, 9) in [rad]."""
    poses = np.broadcast_to(base, (len(turns), 14, 2)).copy()
    for j, name in enumerate(LIMBS):  # PARTS order: parents before children.
        part = PARTS[PART_INDEX[name]]
        pivot = poses[:, KEYPOINT_INDEX[part.proximal]][:, None]
        c, s = np.cos(turns[:, j])[:, None], np.sin(turns[:, j])[:, None]
        moved = _descendants(name)
        d = poses[:, moved] - pivot
        poses[:, moved] = pivot + np.stack([c * d[..., 0] - s * d[..., 1],
                                            s * d[..., 0] + c * d[..., 1]], axis=-1)  # fmt: skip
    return poses


OTHERS = posed(
    STANDING,
    np.array(
        [
            [-2.6, 2.6, 0, 0, 0, 0, 0, 0, 0],  # arms up
            [-1.5, 1.5, 0, 0, 0, 0, 0, 0, 0],  # T pose
            [0, 0, 0, 1.2, 0, 0, 0, -2.4, 0],  # tree
            [0, 0, -0.9, 0.6, 0, 0, 0, -0.5, 0],  # lunge
        ]
    ),
)


def make_features(n: int, kind: str, seed: int = 0) -> np.ndarray:
    """(n, 28) features of normalized synthetic poses of ``kind``."""
    rng = np.random.default_rng(seed)
    out = np.empty((n, 28))
    for start in range(0, n, GEN_CHUNK):
        m = min(GEN_CHUNK, n - start)
        if kind == "random":
            poses = posed(STANDING, rng.uniform(-np.pi, np.pi, (m, len(LIMBS))))
        else:
            n_target = int(round(0.6 * m))
            target = np.broadcast_to(STANDING, (n_target, 14, 2))
            base = OTHERS[rng.integers(0, len(OTHERS), m - n_target)]
            outliers = posed(base, rng.normal(scale=0.35, size=(m - n_target, len(LIMBS))))
            poses = np.concatenate([target, outliers])
            poses = poses[rng.permutation(m)]
        poses = poses + rng.normal(scale=2.0, size=poses.shape)
        out[start : start + m] = feature_vector(normalize(poses))
    return out


def make_keypoints(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(n, 14, 2) poses [px] shaped like search results, and the (n,) target mask."""
    rng = np.random.default_rng(seed)
    tree = OTHERS[2]
    out = np.empty((n, 14, 2))
    is_target = np.zeros(n, dtype=bool)
    for start in range(0, n, GEN_CHUNK):
        m = min(GEN_CHUNK, n - start)
        n_t = int(round(0.55 * m))
        n_rel = int(round(0.6 * (m - n_t)))
        target = np.broadcast_to(tree, (n_t, 14, 2)) + rng.normal(scale=2.0, size=(n_t, 14, 2))
        flip = rng.random(n_t) < 0.5
        target[flip] = mirror(target[flip], axis_x=50.0)
        n_sw = int(round(0.1 * n_t))
        target[:n_sw] = target[:n_sw][:, MIRROR_PERMUTATION]
        base = OTHERS[[0, 1, 3]][rng.integers(0, 3, n_rel)]
        related = posed(base, rng.normal(scale=0.3, size=(n_rel, len(LIMBS))))
        random = posed(STANDING, rng.uniform(-np.pi, np.pi, (m - n_t - n_rel, len(LIMBS))))
        poses = np.concatenate([target, related, random])
        poses[n_t:] += rng.normal(scale=2.0, size=poses[n_t:].shape)
        order = rng.permutation(m)
        out[start : start + m] = poses[order]
        is_target[start : start + m] = (np.arange(m) < n_t)[order]
    return out, is_target


def run_consensus(path: Path) -> dict:
    """One find_consensus run in this process on the keypoints saved at ``path``."""
    with np.load(path) as npz:
        keypoints, target = npz["keypoints"], npz["target"]
    rss_before = _rss_mib("VmRSS")
    tracemalloc.start()
    t0 = time.perf_counter()
    result = find_consensus(keypoints)
    seconds = time.perf_counter() - t0
    _, traced_peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    scores = purity_recall(result, target)
    return {
        "n": len(keypoints),
        "seconds": seconds,
        "traced_peak_mib": traced_peak / 2**20,
        "rss_peak_mib": _rss_mib("VmHWM"),
        "rss_before_mib": rss_before,
        "converged": result.converged,
        "levels": result.n_levels,
        "n_final": len(result.indices),
        "purity": scores.final_purity,
        "recall": scores.final_recall,
        "swapped": int(result.swapped.sum()),
    }


def _rss_mib(field: str) -> float:
    """``VmHWM`` (peak) or ``VmRSS`` (current) of this process in [MiB].

    ``ru_maxrss`` is not used: Linux carries the parent's peak across fork and
    exec, so a child would report at least the parent's peak.
    """
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith(field + ":"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def run_one(path: Path, silhouette: str, sample_size: int, reference_size: int) -> dict:
    """One clustering run in this process on the features saved at ``path``."""
    features = np.load(path)
    n = len(features)
    rss_before = _rss_mib("VmRSS")
    tracemalloc.start()
    t0 = time.perf_counter()
    result = binary_silhouette_clustering(
        features, silhouette=silhouette, sample_size=sample_size, reference_size=reference_size
    )
    seconds = time.perf_counter() - t0
    _, traced_peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return {
        "n": n,
        "silhouette": silhouette,
        "sample_size": sample_size,
        "reference_size": reference_size,
        "seconds": seconds,
        "traced_peak_mib": traced_peak / 2**20,
        "rss_peak_mib": _rss_mib("VmHWM"),
        "rss_before_mib": rss_before,
        "features_mib": features.nbytes / 2**20,
        "converged": result.converged,
        "reason": result.reason,
        "n_final": len(result.indices),
        "methods": [lv.silhouette_method for lv in result.levels],
        "levels": [
            {
                "kept": lv.kept_indices.tolist() if n <= EXACT_UP_TO else None,
                "kept_size": lv.kept_size,
                "kept_silhouette": lv.kept_silhouette,
                "discarded_silhouette": lv.discarded_silhouette,
                "kept_se": lv.kept_silhouette_se,
                "discarded_se": lv.discarded_silhouette_se,
            }
            for lv in result.levels
        ],
    }


def spawn(path: Path, silhouette: str, sample_size: int = 1000, reference: int = 20_000) -> dict:
    """Run :func:`run_one` in a fresh interpreter so its peak RSS is its own."""
    out = subprocess.run(
        [
            sys.executable,
            __file__,
            "--one",
            str(path),
            silhouette,
            str(sample_size),
            str(reference),
        ],
        check=True,
        capture_output=True,
        text=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def silhouette_difference(exact: dict, approx: dict) -> tuple[float, float, int]:
    """Largest |exact - sampled| silhouette, and in standard errors, over the
    leading levels whose splits are identical in both runs."""
    worst, worst_z, common = 0.0, 0.0, 0
    for le, la in zip(exact["levels"], approx["levels"]):
        if le["kept"] != la["kept"]:
            break  # The runs diverged (different kept cluster); later levels differ.
        common += 1
        for key in ("kept", "discarded"):
            diff = abs(le[f"{key}_silhouette"] - la[f"{key}_silhouette"])
            worst = max(worst, diff)
            if la[f"{key}_se"] > 0:
                worst_z = max(worst_z, diff / la[f"{key}_se"])
    return worst, worst_z, common


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="skip N = 1,000,000")
    parser.add_argument("--one", nargs=4, metavar=("NPY", "SILHOUETTE", "SAMPLE", "REFERENCE"))
    parser.add_argument("--consensus-only", action="store_true", help="only the consensus step")
    parser.add_argument("--consensus", metavar="NPZ", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.consensus:
        print(json.dumps(run_consensus(Path(args.consensus))))
        return
    if args.one:
        path, sil, m, r = args.one
        print(json.dumps(run_one(Path(path), sil, int(m), int(r))))
        return
    with tempfile.TemporaryDirectory() as tmp:
        if not args.consensus_only:
            closed_form_silhouette()
            run_all(args.quick, Path(tmp))
        run_consensus_all(args.quick, Path(tmp))


def closed_form_silhouette(n: int = 8_000) -> None:
    """The squared-Euclidean silhouette by its closed form (what the package uses)
    against the pairwise sums and scikit-learn, on the same split of n poses."""
    from sklearn.metrics import silhouette_samples as sk_silhouette

    from humanoid_pose.consensus import silhouette as sil

    x = make_features(n, "structured")
    labels = (x[:, 0] > np.median(x[:, 0])).astype(int)
    t0 = time.perf_counter()
    closed = sil.silhouette_samples(x, labels, metric="sqeuclidean")  # The closed form.
    t_closed = time.perf_counter() - t0
    t0 = time.perf_counter()
    onehot = np.eye(2)[labels]
    sums = np.zeros((n, 2))
    for r0 in range(0, n, 1024):  # The pairwise method it replaced, in blocks.
        sums[r0 : r0 + 1024] = cdist(x[r0 : r0 + 1024], x, "sqeuclidean") @ onehot
    pairwise = sil._silhouette_from_sums(sums, labels, np.bincount(labels))
    t_pair = time.perf_counter() - t0
    t0 = time.perf_counter()
    reference = sk_silhouette(x, labels, metric="sqeuclidean")
    t_sk = time.perf_counter() - t0
    print(
        f"Squared-Euclidean silhouette of {n:,} poses: closed form {1000 * t_closed:.0f} ms, "
        f"pairwise {t_pair:.2f} s (ratio {t_pair / t_closed:.0f}x), scikit-learn "
        f"{t_sk:.2f} s; max |closed - pairwise| {np.abs(closed - pairwise).max():.1e}, "
        f"max |closed - scikit-learn| {np.abs(closed - reference).max():.1e}\n",
        flush=True,
    )


def run_all(quick: bool, tmp: Path) -> None:
    """Generate the data sets once, then time every configuration in a subprocess."""

    sizes = [n for n in SIZES if not (quick and n >= 1_000_000)]
    paths = {}
    for n in sizes:
        for kind in KINDS:
            paths[n, kind] = tmp / f"{kind}_{n}.npy"
            np.save(paths[n, kind], make_features(n, kind))
    print(
        "Clustering runs (silhouette='auto', threshold 0.8, min_cluster_size 5, "
        "sample 1000 / reference 20000 per cluster):"
    )
    print(
        f"{'N':>9} {'kind':>10} {'time[s]':>8} {'traced[MiB]':>11} {'RSS[MiB]':>9} "
        f"{'base[MiB]':>9} {'levels':>6} {'methods':>14}  outcome"
    )
    for n in sizes:
        for kind in KINDS:
            r = spawn(paths[n, kind], "auto")
            methods = "+".join(sorted(set(r["methods"])))
            print(
                f"{n:>9,} {kind:>10} {r['seconds']:>8.2f} {r['traced_peak_mib']:>11.1f} "
                f"{r['rss_peak_mib']:>9.0f} {r['rss_before_mib']:>9.0f} {len(r['levels']):>6} "
                f"{methods:>14}  {r['reason']} ({r['n_final']} poses)",
                flush=True,
            )

    print("\nExact vs sampled silhouette on the same k-means splits:")
    print(
        f"{'N':>9} {'kind':>10} {'sample':>6} {'ref':>6} {'exact[s]':>8} {'sampled[s]':>10} "
        f"{'ratio':>6} {'max|diff|':>10} {'max z':>6} {'levels':>6} {'SE(level 1)':>11}"
    )
    for n in [n for n in sizes if n <= EXACT_UP_TO]:
        for kind in KINDS:
            exact = spawn(paths[n, kind], "exact")
            for m, ref in COMPARE_SAMPLES:
                approx = spawn(paths[n, kind], "sampled", m, ref)
                diff, z, common = silhouette_difference(exact, approx)
                se = approx["levels"][0]["kept_se"] if approx["levels"] else float("nan")
                print(
                    f"{n:>9,} {kind:>10} {m:>6} {ref:>6} {exact['seconds']:>8.2f} "
                    f"{approx['seconds']:>10.2f} {exact['seconds'] / approx['seconds']:>6.2f} "
                    f"{diff:>10.2e} {z:>6.2f} {common:>6} {se:>11.4f}",
                    flush=True,
                )


def run_consensus_all(quick: bool, tmp: Path) -> None:
    """The consensus step at every size, each in a fresh interpreter."""
    sizes = [n for n in SIZES if not (quick and n >= 1_000_000)]
    print("\nConsensus step (find_consensus: alignment, labels, hierarchy, consensus set):")
    print(
        f"{'N':>9} {'time[s]':>8} {'traced[MiB]':>11} {'RSS[MiB]':>9} {'base[MiB]':>9} "
        f"{'levels':>6} {'final':>8} {'purity':>6} {'recall':>6} {'swapped':>8}"
    )
    for n in sizes:
        path = tmp / f"consensus_{n}.npz"
        keypoints, target = make_keypoints(n)
        np.savez(path, keypoints=keypoints, target=target)
        del keypoints, target
        out = subprocess.run(
            [sys.executable, __file__, "--consensus", str(path)],
            check=True,
            capture_output=True,
            text=True,
        )
        r = json.loads(out.stdout.strip().splitlines()[-1])
        print(
            f"{n:>9,} {r['seconds']:>8.2f} {r['traced_peak_mib']:>11.1f} {r['rss_peak_mib']:>9.0f} "
            f"{r['rss_before_mib']:>9.0f} {r['levels']:>6} {r['n_final']:>8} "
            f"{r['purity']:>6.3f} {r['recall']:>6.3f} {r['swapped']:>8}",
            flush=True,
        )
        if n == 1_000_000:
            ok = r["seconds"] < 60 and r["rss_peak_mib"] < 8 * 1024
            print(
                f"issue 12 target, 10^6 poses in < 60 s and < 8 GB: {'PASS' if ok else 'FAIL'} "
                f"({r['seconds']:.1f} s, peak RSS {r['rss_peak_mib'] / 1024:.2f} GiB)"
            )


if __name__ == "__main__":
    main()
