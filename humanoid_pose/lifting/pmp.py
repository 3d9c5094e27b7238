"""Projected matching pursuit (Ramakrishna, Kanade & Sheikh, ECCV 2012).

Written from the paper's description. The 3D pose is the corpus mean plus a
sparse combination of atoms of an overcomplete dictionary (the PCA bases of
clusters of the corpus, their cluster offsets and a global PCA basis). Greedily,
the atom whose *projection* best explains the 2D residual is added, the
coefficients are re-estimated by least squares under the anthropometric
constraint (the sum of squared limb lengths equals the corpus value, solved
exactly by a one-dimensional secular equation), and the camera is re-estimated;
this repeats until the residual stops falling. Intrinsics are fixed; the
extrinsics (rotation, translation) are estimated. For perspective inputs the
weak-perspective solution is refined with the exact pinhole model by rescaling
each 2D point by its current depth (the coefficient step stays linear).

Over CONTRIBUTING.md's 300 lines because it is one method: the dictionary (built from
the corpus, cached) and the lift that searches it.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy import linalg, optimize

from humanoid_pose.errors import InvalidKeypointsError
from humanoid_pose.lifting.camera import ProjectionCamera, batched_weak_cost, fit_camera
from humanoid_pose.lifting.corpus import default_corpus, load_corpus
from humanoid_pose.lifting.frames import (
    BONE_MATRIX,
    LIMBS,
    TORSO_MASK,
    canonicalize,
    limb_flip,
    mirror_3d,
    recanonicalize,
)
from humanoid_pose.lifting.results import LiftCandidate, make_candidate, rank_candidates
from humanoid_pose.skeleton import KEYPOINT_INDEX, NUM_KEYPOINTS, as_keypoints

__all__ = ["PoseDictionary", "as_dictionary", "build_dictionary", "default_dictionary", "lift_pmp"]

_EXEMPLAR_STARTS = 4  # PMP restarts from the best-matching corpus exemplars.
_MAX_ATOMS = 12  # Largest number of dictionary atoms PMP combines.
_PMP_REL_TOL = 1e-3  # PMP stops when an atom lowers the residual by less than this fraction.
_PMP_ALTERNATIONS = 3  # Coefficient/camera alternations after each added atom.
_PRIOR_WEIGHT = 2e-3  # Ridge on coefficients, times their corpus variance [m^2 per unit].


@dataclass(frozen=True, eq=False)
class PoseDictionary:
    """The overcomplete basis of PMP, learnt from a corpus of 3D poses.

    Closed under left-right mirroring (the corpus is symmetrised and every
    cluster atom has its mirror), so a mirrored 2D pose lifts to the mirrored 3D
    pose.

    Attributes:
        mean: (14, 3) mean body-frame pose [m].
        atoms: (K, 14, 3) unit-norm basis poses.
        atom_std: (K,) corpus standard deviation of each atom's coefficient [m].
        exemplars: (E,) indices of the atoms that are corpus poses (exemplars).
        exemplar_norms: (E,) their coefficient that reproduces the corpus pose [m].
        corpus: (M, 14, 3) the symmetrised canonical corpus [m], for the prior.
        limb_sq_sum: Corpus median of the sum of squared bone lengths [m^2].
        height: Corpus median standing height proxy (head to lowest ankle) [m].
    """

    mean: np.ndarray
    atoms: np.ndarray
    atom_std: np.ndarray
    exemplars: np.ndarray
    exemplar_norms: np.ndarray
    corpus: np.ndarray
    limb_sq_sum: float
    height: float

    def __post_init__(self) -> None:
        k = len(self.atoms)
        if self.mean.shape != (NUM_KEYPOINTS, 3) or self.atoms.shape[1:] != (NUM_KEYPOINTS, 3):
            raise InvalidKeypointsError(
                f"mean must be (14, 3) and atoms (K, 14, 3). Got {self.mean.shape}, "
                f"{self.atoms.shape}."
            )
        if self.atom_std.shape != (k,) or self.exemplars.shape != self.exemplar_norms.shape:
            raise InvalidKeypointsError("atom_std must be (K,), exemplar_norms as exemplars.")

    def compose(self, coefficients: np.ndarray, atoms: np.ndarray | None = None) -> np.ndarray:
        """Pose (14, 3) = mean + sum_i coefficients[i] * atoms[i] (all atoms or a subset)."""
        sel = np.arange(len(self.atoms)) if atoms is None else np.asarray(atoms)
        return self.mean + np.tensordot(coefficients, self.atoms[sel], axes=1)

    def implausibility(self, keypoints_3d: np.ndarray) -> float:
        """RMS joint distance to the nearest corpus pose, over the body height."""
        diff = self.corpus - keypoints_3d[None]
        d2 = np.einsum("mkd,mkd->m", diff, diff) / NUM_KEYPOINTS
        return float(np.sqrt(d2.min()) / self.height)


def _cluster_pca(data: np.ndarray, n_components: int) -> tuple[np.ndarray, np.ndarray]:
    centred = data - data.mean(axis=0)
    _, s, vt = np.linalg.svd(centred, full_matrices=False)
    n = min(n_components, len(s))
    return vt[:n], s[:n] / np.sqrt(max(len(data) - 1, 1))


def build_dictionary(
    corpus: npt.ArrayLike,
    *,
    n_clusters: int = 6,
    n_components: int = 4,
    n_global: int = 12,
    n_exemplars: int = 1500,
    max_prior_poses: int = 4000,
    seed: int = 0,
) -> PoseDictionary:
    """Learn the PMP dictionary from a corpus of 3D poses.

    The corpus is canonicalized (:func:`canonicalize`) and symmetrised by adding
    every pose's mirror. Atoms: the global PCA basis (``n_global``), and for each
    of ``n_clusters`` k-means clusters of the *unsymmetrised* corpus its offset
    from the mean and its ``n_components`` PCA directions, each with its mirror.

    Args:
        corpus: (M, 14, 3) poses [m], z up; M >= 2 * n_clusters.
        n_clusters: k-means clusters.
        n_components: PCA directions per cluster.
        n_global: Global PCA directions.
        max_prior_poses: Poses kept for the nearest-pose prior.
        seed: Seed of k-means and the subsample.

    Returns:
        The :class:`PoseDictionary`.

    Raises:
        InvalidKeypointsError: On a wrong shape, NaNs or too few poses.
    """
    # Deferred: scikit-learn takes about 2 s to import and only this builder needs it.
    from sklearn.cluster import KMeans

    arr, _ = as_keypoints(corpus, dim=3, name="corpus")
    if not np.isfinite(arr).all():
        raise InvalidKeypointsError("corpus contains NaN or infinite values.")
    if len(arr) < 2 * n_clusters:
        raise InvalidKeypointsError(
            f"corpus needs at least {2 * n_clusters} poses for {n_clusters} clusters. "
            f"Got {len(arr)}."
        )
    canon, _, _ = canonicalize(arr)
    sym = np.concatenate([canon, mirror_3d(canon)])
    flat = sym.reshape(len(sym), -1)
    mean = flat.mean(axis=0)
    atoms = []
    g_dirs, _ = _cluster_pca(flat, n_global)
    atoms.extend(g_dirs)
    labels = KMeans(n_clusters, n_init=1, max_iter=100, random_state=seed).fit_predict(
        canon.reshape(len(canon), -1)
    )
    for k in range(n_clusters):
        members = canon[labels == k].reshape(-1, NUM_KEYPOINTS * 3)
        if len(members) < 2:
            continue
        offset = members.mean(axis=0) - mean
        dirs, _ = _cluster_pca(members, n_components)
        for vec in (offset, *dirs):
            norm = np.linalg.norm(vec)
            if norm < 1e-9:
                continue
            unit = vec / norm
            mirrored = mirror_3d(unit.reshape(NUM_KEYPOINTS, 3)).ravel()
            atoms.extend([unit, mirrored])
    # Exemplars: corpus poses themselves (offsets from the mean), as Ramakrishna et al.
    # also allow; a few of them reproduce a pose far from every cluster subspace.
    rng = np.random.default_rng(seed)
    exemplars, exemplar_norms = [], []
    if n_exemplars > 0:
        pick = rng.choice(len(canon), min(n_exemplars, len(canon)), replace=False)
        ex = canon[pick].reshape(len(pick), -1) - mean
        ex_m = mirror_3d(canon[pick]).reshape(len(pick), -1) - mean
        for vec in np.concatenate([ex, ex_m]):
            norm = np.linalg.norm(vec)
            if norm > 1e-9:
                exemplars.append(len(atoms))
                exemplar_norms.append(norm)
                atoms.append(vec / norm)
    atoms_arr = np.asarray(atoms)
    coeffs = (flat - mean) @ atoms_arr.T
    atom_std = np.maximum(coeffs.std(axis=0), 1e-6)
    keep = sym if len(sym) <= max_prior_poses else sym[rng.choice(len(sym), max_prior_poses, False)]
    bones = np.einsum("lk,mkd->mld", BONE_MATRIX, sym)
    limb_sq_sum = float(np.median(np.einsum("mld,mld->m", bones, bones)))
    ankles = sym[:, [KEYPOINT_INDEX["left_ankle"], KEYPOINT_INDEX["right_ankle"]], 2].min(axis=1)
    height = float(np.median(sym[:, KEYPOINT_INDEX["head"], 2] - ankles))
    return PoseDictionary(
        mean=mean.reshape(NUM_KEYPOINTS, 3),
        atoms=atoms_arr.reshape(-1, NUM_KEYPOINTS, 3),
        atom_std=atom_std,
        exemplars=np.asarray(exemplars, dtype=int),
        exemplar_norms=np.asarray(exemplar_norms, dtype=float),
        corpus=np.ascontiguousarray(keep),
        limb_sq_sum=limb_sq_sum,
        height=max(height, 1e-3),
    )


def solve_limb_constrained(
    a: np.ndarray,
    b: np.ndarray,
    ridge: np.ndarray,
    quad: np.ndarray,
    lin: np.ndarray,
    const: float,
) -> np.ndarray:
    """min ||A w - b||^2 + w^T diag(ridge) w  s.t.  w^T Q w + 2 q^T w + q0 = 0.

    Lagrange: (A^T A + diag(ridge) + lam Q) w = A^T b - lam q. With the
    generalized eigenvectors V (V^T H0 V = I, V^T Q V = diag(e)) the constraint
    is a monotone function of lam on (-1/max(e), inf), solved by Brent's method.
    When the constraint cannot be met exactly the closest feasible end is taken.
    """
    h0 = a.T @ a + np.diag(ridge)
    e, v = linalg.eigh(quad, h0)
    e = np.maximum(e, 0.0)
    atb = v.T @ (a.T @ b)
    vq = v.T @ lin

    def weights(lam: float) -> np.ndarray:
        return v @ ((atb - lam * vq) / (1.0 + lam * e))

    def g(lam: float) -> float:
        w = weights(lam)
        return float(w @ quad @ w + 2.0 * lin @ w + const)

    g0 = g(0.0)
    if abs(g0) < 1e-12:
        return weights(0.0)
    emax = float(e.max()) if len(e) else 0.0
    if emax <= 1e-12:
        return weights(0.0)
    lo_end = -1.0 / emax
    if g0 > 0:  # Limbs too long: a positive multiplier shrinks them.
        hi = 1.0
        while g(hi) > 0 and hi < 1e12:
            hi *= 10.0
        if g(hi) > 0:
            return weights(hi)
        lam = optimize.brentq(g, 0.0, hi, xtol=1e-12, maxiter=200)
    else:  # Too short: move towards the pole, where the solution grows.
        span = -lo_end
        lo = lo_end + span * 1e-9
        if g(lo) < 0:
            return weights(lo)
        lam = optimize.brentq(g, lo, 0.0, xtol=1e-14, maxiter=200)
    return weights(lam)


@dataclass
class _PmpState:
    sel: list[int]
    coef: np.ndarray
    pose: np.ndarray
    camera: ProjectionCamera
    error: float


class _PmpProblem:
    """One 2D pose to explain with one dictionary and one camera model."""

    def __init__(
        self,
        pose_2d: np.ndarray,
        visible: np.ndarray,
        dictionary: PoseDictionary,
        model: str,
        focal_length: float | None,
        principal_point: np.ndarray,
    ) -> None:
        self.u = pose_2d
        self.vis = visible
        self.d = dictionary
        self.model = model
        self.focal = focal_length
        self.pp = principal_point
        # Pieces of the limb constraint: bone vectors of the mean and of every atom.
        self.mean_bones = (BONE_MATRIX @ dictionary.mean).ravel()
        self.atom_bones = np.einsum("lk,akd->ald", BONE_MATRIX, dictionary.atoms).reshape(
            len(dictionary.atoms), -1
        )
        self.c0 = float(self.mean_bones @ self.mean_bones) - dictionary.limb_sq_sum
        self.ridge_all = _PRIOR_WEIGHT * dictionary.height**2 / dictionary.atom_std**2

    def camera(self, pose: np.ndarray, initial: ProjectionCamera | None = None) -> ProjectionCamera:
        return fit_camera(
            pose[self.vis],
            self.u[self.vis],
            model=self.model,
            focal_length=self.focal,
            principal_point=self.pp,
            initial=initial,
        )

    def torso_camera(self, pose: np.ndarray) -> ProjectionCamera:
        """Initial camera from the nearly rigid torso, so bent limbs cannot tilt it."""
        torso = self.vis & TORSO_MASK
        if torso.sum() < 4:
            return self.camera(pose)
        cam = fit_camera(
            pose[torso],
            self.u[torso],
            model="weak-perspective",
            focal_length=self.focal,
            principal_point=self.pp,
        )
        if self.model == "perspective":
            return self.camera(pose, cam.replace(model="perspective"))
        return self.camera(pose, cam)

    def error(self, pose: np.ndarray, camera: ProjectionCamera) -> float:
        r = camera.project(pose[self.vis]) - self.u[self.vis]
        return float(np.sqrt(np.mean(np.sum(r**2, axis=1))))

    def plane_targets(self, pose: np.ndarray, camera: ProjectionCamera) -> np.ndarray:
        """2D points in metric camera-plane units: targets of R[:2] X + t[:2]."""
        uc = self.u[self.vis] - camera.principal_point
        if camera.model == "perspective":
            depth = camera.to_camera(pose[self.vis])[:, 2:3]
        else:
            depth = camera.translation[2]
        return uc * depth / camera.focal_length

    def residual(self, pose: np.ndarray, camera: ProjectionCamera) -> np.ndarray:
        """Centred camera-plane residual (V, 2); the free 2D translation is eliminated."""
        r2 = camera.rotation[:2]
        r = self.plane_targets(pose, camera) - pose[self.vis] @ r2.T
        return r - r.mean(axis=0)

    def projected_atoms(
        self, camera: ProjectionCamera, sel: np.ndarray | None = None
    ) -> np.ndarray:
        atoms = self.d.atoms if sel is None else self.d.atoms[sel]
        p = np.einsum("ij,kpj->kpi", camera.rotation[:2], atoms[:, self.vis])
        return p - p.mean(axis=1, keepdims=True)

    def solve_coefficients(
        self, sel: list[int], pose: np.ndarray, camera: ProjectionCamera
    ) -> np.ndarray:
        idx = np.asarray(sel)
        targets = self.plane_targets(pose, camera)
        mean_proj = self.d.mean[self.vis] @ camera.rotation[:2].T
        b = targets - mean_proj
        b = (b - b.mean(axis=0)).ravel()
        a = self.projected_atoms(camera, idx).reshape(len(idx), -1).T
        return solve_limb_constrained(
            a,
            b,
            self.ridge_all[idx],
            self.atom_bones[idx] @ self.atom_bones[idx].T,
            self.atom_bones[idx] @ self.mean_bones,
            self.c0,
        )

    def refit(self, sel: list[int], coef: np.ndarray, camera: ProjectionCamera) -> _PmpState:
        pose = self.d.compose(coef, sel)
        cam = camera
        for _ in range(_PMP_ALTERNATIONS):
            coef = self.solve_coefficients(sel, pose, cam)
            pose = self.d.compose(coef, sel)
            cam = self.camera(pose, cam)
        return _PmpState(list(sel), coef, pose, cam, self.error(pose, cam))

    def pursue(self, sel: list[int], coef: np.ndarray) -> _PmpState:
        """Projected matching pursuit from a starting selection."""
        pose = self.d.compose(coef, sel) if sel else self.d.mean.copy()
        cam = self.camera(pose) if sel else self.torso_camera(pose)
        state = (
            self.refit(sel, coef, cam)
            if sel
            else _PmpState([], np.zeros(0), pose, cam, self.error(pose, cam))
        )
        while len(state.sel) < _MAX_ATOMS:
            r = self.residual(state.pose, state.camera)
            proj = self.projected_atoms(state.camera)
            norms = np.sqrt(np.einsum("kpi,kpi->k", proj, proj))
            scores = np.abs(np.einsum("kpi,pi->k", proj, r)) / np.maximum(norms, 1e-12)
            scores[state.sel] = -np.inf
            best = int(np.argmax(scores))
            trial = self.refit(state.sel + [best], np.append(state.coef, 0.0), state.camera)
            if trial.error > state.error * (1.0 - _PMP_REL_TOL):
                break
            state = trial
        return state

    def from_pose(self, target: np.ndarray) -> _PmpState:
        """Start PMP from a 3D pose: greedy 3D pursuit of its atoms, then 2D pursuit."""
        resid = (target - self.d.mean).ravel()
        flat = self.d.atoms.reshape(len(self.d.atoms), -1)
        sel: list[int] = []
        coef = np.zeros(0)
        for _ in range(_MAX_ATOMS // 2):
            cur = resid - (coef @ flat[sel] if sel else 0.0)
            scores = np.abs(flat @ cur)
            scores[sel] = -np.inf
            sel.append(int(np.argmax(scores)))
            coef = np.linalg.lstsq(flat[sel].T, resid, rcond=None)[0]
        return self.pursue(sel, coef)


def lift_pmp(
    pose_2d: np.ndarray,
    visible: np.ndarray,
    dictionary: PoseDictionary,
    model: str,
    focal: float | None,
    pp: np.ndarray,
    norm: float,
) -> tuple[LiftCandidate, ...]:
    problem = _PmpProblem(pose_2d, visible, dictionary, model, focal, pp)
    states = [problem.pursue([], np.zeros(0))]
    if len(dictionary.exemplars):
        # Start from the exemplars whose best weak-perspective view matches the input.
        poses = (
            dictionary.mean
            + dictionary.exemplar_norms[:, None, None] * dictionary.atoms[dictionary.exemplars]
        )
        cost = batched_weak_cost(poses[:, visible], pose_2d[visible])
        for e in np.argsort(cost)[:_EXEMPLAR_STARTS]:
            states.append(
                problem.pursue([int(dictionary.exemplars[e])], dictionary.exemplar_norms[[e]])
            )
    best = min(states, key=lambda s: s.error)
    # Depth-flip restarts: reflect each limb of the best solution about its root.
    for pivot, joints in LIMBS:
        flipped = limb_flip(best.pose, best.camera, joints, pivot)
        states.append(problem.from_pose(canonicalize(flipped)[0]))
    cands = []
    for s in states:
        pose, cam = recanonicalize(s.pose, s.camera)
        cands.append(make_candidate(pose, cam, s.error, norm, dictionary.implausibility(pose)))
    return rank_candidates(cands)


@functools.lru_cache(maxsize=4)
def default_dictionary() -> PoseDictionary:
    """The dictionary of the default corpus (built once per process)."""
    return build_dictionary(default_corpus())


def as_dictionary(corpus: Any) -> PoseDictionary:
    """A dictionary from poses (M, 14, 3) [m], a corpus ``.npz`` path, a dictionary or None."""
    if corpus is None:
        return default_dictionary()
    if isinstance(corpus, PoseDictionary):
        return corpus
    if isinstance(corpus, str) or hasattr(corpus, "__fspath__"):
        return build_dictionary(load_corpus(corpus))
    return build_dictionary(corpus)
