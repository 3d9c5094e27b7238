"""Learning postures from real photographs of real people: the development set.

Data: ``../shared/data/real_postures`` (194 photos: tree pose 46, warrior II 46,
goddess pose 50, downward dog 52; many people, mostly frontal; read from there,
never copied). For each posture, ``learn_pose`` through the folder source on

* the **pure** set (every photo shows the posture), and
* a **contaminated** set like a search result: the posture's photos (55 %) and
  the other three postures' (45 %, evenly, seed 0), linked into a temporary
  folder whose link names carry the truth.

Per run: converged, the rule that ended the clustering, levels, final cluster
size, purity and recall (against the folders), the member views' azimuth spread,
what decided depth, PA-MPJPE of the learned 3D pose against the catalog posture
where there is one (tree pose, warrior II; the better of the posture and its
mirror), beside it in the same run the approximate pose's single-view lift and
the flat guess (the approximate pose with no depth), the free foot's gap to the
standing leg (tree pose), upright from standing, repaired, and the time per
stage. Run:  python benchmarks/bench_real_photos.py  [--quick: pure sets only]
"""

from __future__ import annotations

import logging
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # The repository: tests' helpers.

import numpy as np  # noqa: E402

from humanoid_pose import learn_pose  # noqa: E402
from humanoid_pose.lifting import view_spread  # noqa: E402
from tests import real_photos as rp  # noqa: E402


def run(query: str, source: str, cache: Path, folder: str) -> dict:
    t0 = time.perf_counter()
    r = learn_pose(query, source=source, cache_dir=cache, workers=2, progress=False)
    wall = time.perf_counter() - t0
    purity, recall = rp.purity_recall(r, folder)
    row = {
        "converged": r.converged,
        "rule": r.clustering.stopping_rule,
        "levels": r.clustering.n_levels,
        "final": len(r.clustering.indices),
        "plausible": r.counts["plausible"],
        "purity": purity,
        "recall": recall,
        "wall": wall,
        "timings": dict(r.timings),
    }
    if r.pose_3d is not None:
        m = r.pose_3d.members
        row["spread"] = view_spread(m.azimuth[m.inlier]) if m is not None else float("nan")
        src = r.pose_3d.depth_source or ()
        row["depth"] = "/".join(sorted(set(src))) or "-"
        posture = rp.QUERIES[query][1]
        if posture is not None:
            row["pa"] = 1000 * rp.catalog_pa_mpjpe(r.pose_3d.keypoints, posture)
            row["pa_approx"] = 1000 * rp.catalog_pa_mpjpe(r.pose_3d_approximate.keypoints, posture)
            row["pa_flat"] = 1000 * rp.catalog_pa_mpjpe(rp.flat_guess(r.pose_2d.keypoints), posture)
        if query == "tree pose":
            row["gap"] = 1000 * rp.free_foot_gap(r.pose_3d.keypoints)
        b = r.balance
        row["upright"] = b.upright
        row["repaired"] = b.repaired
        row["fell"] = "" if b.fell_at is None else f"{b.fell_at:.1f} s {b.fell_phase}"
    return row


def fmt(v, spec: str = ".0f") -> str:
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "-"
    return format(v, spec) if isinstance(v, float) else str(v)


def main() -> None:
    logging.basicConfig(level=logging.ERROR)
    if not rp.available():
        sys.exit(f"The development set is not at {rp.DEV_SET}.")
    quick = "--quick" in sys.argv
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        cache = Path(tmp) / "cache"
        for query, (folder, _) in rp.QUERIES.items():
            rows.append((query, "pure", run(query, f"folder:{rp.DEV_SET}", cache, folder)))
            if not quick:
                mixed = rp.contaminated_folder(query, Path(tmp) / folder)
                rows.append((query, "55 %", run(query, f"folder:{mixed}", cache, folder)))
    print(
        "| posture | set | conv. | rule | levels | final / plausible | purity | recall "
        "| view spread [deg] | depth | PA-MPJPE [mm] | approx. lift | flat | free-foot gap [mm] "
        "| upright | repaired | fell |"
    )
    print("|" + "---|" * 17)
    for query, kind, r in rows:
        print(
            f"| {query} | {kind} | {r['converged']} | {r['rule']} | {r['levels']} "
            f"| {r['final']} / {r['plausible']} | {fmt(r['purity'], '.2f')} "
            f"| {fmt(r['recall'], '.2f')} | {fmt(r.get('spread'))} | {r.get('depth', '-')} "
            f"| {fmt(r.get('pa'))} | {fmt(r.get('pa_approx'))} | {fmt(r.get('pa_flat'))} "
            f"| {fmt(r.get('gap'))} | {r.get('upright', '-')} | {r.get('repaired', '-')} "
            f"| {r.get('fell') or '-'} |"
        )
    print()
    stages = list(dict.fromkeys(k for _, _, r in rows for k in r["timings"]))
    print("| posture | set | " + " | ".join(stages) + " | wall [s] |")
    print("|" + "---|" * (len(stages) + 3))
    for query, kind, r in rows:
        t = " | ".join(fmt(r["timings"].get(s), ".1f") for s in stages)
        print(f"| {query} | {kind} | {t} | {r['wall']:.1f} |")


if __name__ == "__main__":
    main()
