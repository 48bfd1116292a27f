"""The clearance NLP's path certificate (postproc.nlp._certify) decides what its plain form decides.

The certificate keeps per-sample and per-interval values between refinements and computes its
bounds with fewer array operations; ``_reference_certify`` below is the plain form it replaced
(every bound recomputed for every sample at every refinement, from the formulas as first written).
Both run on seeded random paths (chair, avoid and rectangle scenes, several margins and sample
densities) and on chair transits; they must agree on the decision, the reason, the samples, the
smallest clearance, every bound and motion bound and which bounds are exact, and on the slot
candidates the nudge takes from the certificate. Floats are compared to 1e-12 m: on the machine
this was written on they agree bit for bit, but the last bits of a matrix product may depend on
the BLAS kernel, which is not what is tested. Seeded; no timing assertions.
"""

import numpy as np
import pytest

import postproc.nlp as N
from editmp.tasks import get_task
from postproc.path import JointPath


# ----------------------------------------------------------------------------- the plain form

def _ref_sphere_bounds(w, F):
    n, K, nb = F.shape[0], len(w.box_names), len(w.bodies)
    T = F[:, w.bjoint]
    C = np.matmul(T[..., :3, :3], w.centres[None, :, :, None])[..., 0] + T[..., :3, 3]
    loc = np.abs((C @ w.Rflat - w.oR).reshape(n, nb, K, 3)) - w.H
    lb = np.sqrt(np.square(np.maximum(loc, 0)).sum(-1)) + np.minimum(loc.max(-1), 0) - w.radii[None, :, None]
    out = np.full((n, nb), np.inf)
    for j, V, starts, bis in w.table_groups:
        out[:, bis] = np.minimum.reduceat(F[:, j, 2, :3] @ V, starts, axis=1) + F[:, j, 2, 3:4] - w.hull_eps[bis]
    lb[:, :, -1] = out
    return np.where(w.pair_ok[None], lb, np.inf)


def _ref_vertex_bounds(w, F, j, b, k):
    T = F[j, w.bjoint[b]]
    V = np.matmul(w.verts[b], np.swapaxes(T[:, :3, :3], 1, 2)) + T[:, None, :3, 3]
    local = np.matmul(np.swapaxes(w.R[k], 1, 2), np.swapaxes(V - w.o[k][:, None, :], 1, 2))
    hi, lo = local.max(axis=2) + w.eps[b][:, None], local.min(axis=2) - w.eps[b][:, None]
    g = np.maximum(lo - w.H[k], -w.H[k] - hi)
    gmax = g.max(-1)
    return np.where(gmax > 0, np.sqrt(np.square(np.maximum(g, 0)).sum(-1)), gmax)


def _ref_axis_radii(w, F):
    n = F.shape[0]
    o = F[:, 1:, :3, 3]
    a = np.einsum("nkij,kj->nki", F[:, 1:, :3, :3], w.axes)
    oa, oo = np.einsum("nki,nki->nk", o, a), np.einsum("nki,nki->nk", o, o)
    rho = np.zeros((n, len(w.bodies), 6))
    for j, bis, P in w.rvert_groups:
        X = F[:, j, :3, :3] @ P + F[:, j, :3, 3:4]
        r2 = np.einsum("nip,nip->np", X, X)[:, None, :] - 2 * (o[:, :j] @ X) + oo[:, :j, None]
        along = a[:, :j] @ X - oa[:, :j, None]
        d = np.sqrt(np.maximum(r2 - along**2, 0)).reshape(n, j, len(bis), 8).max(axis=3)
        rho[:, bis, :j] = np.swapaxes(d, 1, 2) + w.reps[bis][None, :, None]
    return rho


def _ref_motion(w, dq, rho, F):
    contrib = dq[:, None, :] * w.mradii[None] * w.moved[None]
    arm = (rho + (np.cumsum(contrib[..., ::-1], axis=-1)[..., ::-1] - contrib)) * w.moved[None]
    tilt = np.sqrt(np.maximum(1 - np.einsum("nki,ki->nk", F[:, 1:, 2, :3], w.axes) ** 2, 0))
    return np.einsum("ni,nbi->nb", dq, arm), np.einsum("ni,nbi->nb", dq * tilt, arm)


class _RefSamples:
    def __init__(self, w, path, s):
        nb, K = len(w.bodies), len(w.box_names)
        self.w, self.path, self.s, self.F = w, path, np.zeros(0), np.zeros((0, 7, 4, 4))
        self.lb, self.level, self.rho = np.zeros((0, nb, K)), np.zeros((0, nb, K), np.int8), np.zeros((0, nb, 6))
        self.add(s)

    def add(self, s_new):
        s_new = np.setdiff1d(np.asarray(s_new, float), self.s)
        if not len(s_new):
            return
        F = N._frames(self.path(s_new))
        order = np.argsort(np.concatenate([self.s, s_new]), kind="stable")
        lev = np.zeros((len(s_new),) + self.level.shape[1:], np.int8)
        lev[:, :, -1] = 2
        self.s = np.concatenate([self.s, s_new])[order]
        self.F = np.concatenate([self.F, F])[order]
        self.lb = np.concatenate([self.lb, _ref_sphere_bounds(self.w, F)])[order]
        self.level = np.concatenate([self.level, lev])[order]
        self.rho = np.concatenate([self.rho, _ref_axis_radii(self.w, F)])[order]

    def motion(self):
        s, w = self.s, self.w
        q, q2 = self.path(s), np.abs(self.path(s, 2))
        mids = (s[1:] + s[:-1]) / 2
        qm, q2m, h = self.path(mids), np.abs(self.path(mids, 2)), (mids - s[:-1])[:, None]
        dq = np.zeros_like(q)
        dq[:-1] = np.abs(qm - q[:-1]) + h**2 / 8 * np.maximum(q2[:-1], q2m)
        dq[1:] = np.maximum(dq[1:], np.abs(q[1:] - qm) + h**2 / 8 * np.maximum(q2[1:], q2m))
        D, Dz = _ref_motion(w, dq, self.rho, self.F)
        out = np.repeat(D[:, :, None], len(w.box_names), axis=2)
        out[:, :, -1] = Dz
        if len(s) >= 2:
            E = np.diff(s)[:, None] ** 2 / 8 * np.maximum(q2[:-1], q2[1:])
            R, ht = w.mradii * w.moved, self.lb[:, :, -1]
            dqs = np.abs(np.diff(q, axis=0)).sum(1)
            L = np.minimum(ht[:-1], ht[1:]) - dqs[:, None] ** 2 * R.max(axis=1)[None] / 8 - E @ R.T
            Lj = np.full_like(ht, np.inf)
            Lj[:-1] = L
            Lj[1:] = np.minimum(Lj[1:], L)
            with np.errstate(invalid="ignore"):
                out[:, :, -1] = np.minimum(out[:, :, -1], np.where(np.isfinite(ht), ht - Lj, np.inf))
        return out

    def tighten(self, mask):
        j, b, k = np.nonzero(mask & (self.level == 0))
        if len(j):
            self.lb[j, b, k] = np.maximum(self.lb[j, b, k], _ref_vertex_bounds(self.w, self.F, j, b, k))
            self.level[j, b, k] = 1

    def make_exact(self, mask):
        for j, bi, k in zip(*np.nonzero(mask & (self.level < 2))):
            self.lb[j, bi, k] = max(self.lb[j, bi, k], self.w.exact(self.F[j], int(bi), int(k))[0])
            self.level[j, bi, k] = 2


def _ref_min_exact(S):
    lb = np.where(np.isfinite(S.lb), S.lb, np.inf)
    for _ in range(64):
        i = np.unravel_index(int(np.argmin(lb)), lb.shape)
        if S.level[i] == 2 or not np.isfinite(lb[i]):
            break
        mask = np.zeros(lb.shape, bool)
        mask[i] = True
        S.make_exact(mask)
        lb[i] = S.lb[i]
    return float(lb.min())


def _reference_certify(w, path, margin, per_segment, depth=N.REFINE_DEPTH):
    S = _RefSamples(w, path, N._grid(path.knots, per_segment))
    for level in range(depth + 1):
        D = S.motion()
        S.tighten(S.lb - D < margin)
        S.make_exact(S.lb - D < margin)
        slack = S.lb - D
        bad, hard = (slack < margin).any(axis=(1, 2)), (S.lb < margin).any(axis=(1, 2))
        if not bad.any():
            return N._Cert(True, "", _ref_min_exact(S), S.s, S.F, S.lb, D, (), S)
        if hard.any() or level == depth:
            j = int(np.argmax(hard)) if hard.any() else int(np.argmax(bad))
            bi, k = np.unravel_index(int(np.argmin(slack[j])), slack[j].shape)
            what = ("clearance below the margin" if hard.any()
                    else f"not certified between samples after {depth} halvings")
            reason = (f"s = {S.s[j]:.4f}: {w.bodies[bi].name} - {w.box_names[k]}: clearance "
                      f"{S.lb[j, bi, k] * 1e3:.2f} mm, motion bound {D[j, bi, k] * 1e3:.2f} mm, "
                      f"margin {margin * 1e3:.1f} mm: {what}")
            return N._Cert(False, reason, _ref_min_exact(S), S.s, S.F, S.lb, D,
                           (float(S.s[j]), w.bodies[bi].name, w.box_names[k]), S)
        j = np.nonzero(bad)[0]
        lo, hi = j[j > 0], j[j < len(S.s) - 1]
        S.add(np.concatenate([(S.s[lo] + S.s[lo - 1]) / 2, (S.s[hi] + S.s[hi + 1]) / 2]))


# ----------------------------------------------------------------------------- agreement

def _close(a, b):
    with np.errstate(invalid="ignore"):  # inf - inf where a pair is not checked
        return a.shape == b.shape and bool(np.all((a == b) | (np.abs(a - b) <= 1e-12)))


def _assert_agree(w, path, margin, per_segment, depth=N.REFINE_DEPTH):
    """The certificate and the plain form agree on everything they return (see the module docstring)."""
    new = N._certify(w, path, margin, per_segment, depth)
    ref = _reference_certify(w, path, margin, per_segment, depth)
    case = (margin, per_segment, ref.reason)
    assert new.ok == ref.ok and new.reason == ref.reason and new.where == ref.where, case
    assert np.array_equal(new.s, ref.s), case
    assert abs(new.min_clearance - ref.min_clearance) <= 1e-12, case
    assert _close(new.F, ref.F) and _close(new.lb, ref.lb) and _close(new.D, ref.D), case
    assert np.array_equal(new.samples.level, ref.samples.level), case
    # what the nudge takes from a certificate next: the slot candidates (vertex bounds added in place)
    near_new, near_ref = N._near(new, w, margin, 1e-3), N._near(ref, w, margin, 1e-3)
    assert [c[:3] + c[4:6] for c in near_new] == [c[:3] + c[4:6] for c in near_ref], case
    assert np.allclose([c[6] for c in near_new], [c[6] for c in near_ref], rtol=0, atol=1e-12), case
    assert _close(new.lb, ref.lb) and np.array_equal(new.samples.level, ref.samples.level), case
    return new


def _random_paths(task, scene, rng, count):
    """Seeded random joint paths of a scene: the task's transit (chair) or demonstration, with its
    waypoints after the first moved by normal noise of a random scale (0 to 0.15 rad)."""
    tau = task.demonstrate(scene, np.random.default_rng(int(rng.integers(1 << 31))))
    W0 = task.law_waypoints(scene, tau)[:task.transit_length()] if task.name == "chair" else np.asarray(tau)
    for _ in range(count):
        W = np.array(W0, float)
        W[1:] += rng.normal(scale=rng.choice([0.0, 0.01, 0.05, 0.15]), size=W[1:].shape)
        yield JointPath(W)


@pytest.mark.parametrize("task_name,seed", [("chair", 0), ("chair", 1), ("avoid", 2), ("rectangle", 3)])
def test_certificate_agrees_with_its_plain_form_on_random_paths(task_name, seed):
    task = get_task(task_name)
    rng = np.random.default_rng(4100 + seed)
    scene = task.sample_scene("high", 4100 + seed)
    w = N._world(scene)
    for path in _random_paths(task, scene, rng, 6):
        for margin, per_segment in ((0.004, 16), (0.0, 4), (float(rng.uniform(0.005, 0.03)), 8)):
            _assert_agree(w, path, margin, per_segment)
        c = _assert_agree(w, path, 10.0, 16)  # every sample closer than that to the table: fails at once
        assert not c.ok and c.reason.endswith("clearance below the margin")


def test_certificate_agrees_on_chair_transits():
    """What the chair's nudge certifies first: law transits of sampled scenes, at the task's margin,
    and nudged-looking variants of them (small moves)."""
    task = get_task("chair")
    rng = np.random.default_rng(4200)
    for seed in range(4200, 4206):
        scene = task.sample_scene("high", seed)
        spec = task.nudge_spec(scene)
        w = N._world(scene)
        for path in _random_paths(task, scene, rng, 2):
            _assert_agree(w, path, spec.margin, spec.samples_per_segment)


@pytest.mark.parametrize("task_name", ["chair", "avoid"])
def test_certificate_agrees_when_it_refines(task_name):
    """Constructed refinements: a margin 0.1 mm below the smallest clearance at a demonstration's
    samples (negative where the demonstration touches an obstacle's model) holds at every sample,
    so that the motion bounds between them decide and the samples are halved (to a depth of 2 and
    of REFINE_DEPTH: the certificate fails, by a new sample below the margin or "not certified
    between samples", or holds)."""
    task = get_task(task_name)
    scene = task.sample_scene("high", 4300)
    w = N._world(scene)
    path = JointPath(task.demonstrate(scene, np.random.default_rng(4300)))
    low = N._certify(w, path, 0.0, 4).min_clearance  # the smallest clearance at those samples
    margin = low - 1e-4
    for depth in (2, N.REFINE_DEPTH):
        c = _assert_agree(w, path, margin, 4, depth)
        assert len(c.s) > len(N._grid(path.knots, 4)) and c.reason.startswith("s = ") != c.ok
