"""Reference seal model: a compliant bellows lip pressed onto the exact surface.

The testboard (and the twin, on a testboard) judges the two seal models under test (Sim-Suction's ring rays and DexNet's
spring pyramid, :mod:`sim.suction.seal`) against this one. It shares neither their rays nor
their criterion (no ring-edge strain, no springs); it models the lip physically:

1. Height field. Rays along the approach from a plane ``cup.standoff`` behind the contact
   point sample the surface under the whole cup: a square grid of pitch ``pitch`` over the
   chamber (inside the lip) and a polar grid (``n_angles`` x radial steps <= ``pitch``) over
   the lip. Height is measured toward the cup from the contact plane.
2. Lip plane. The bellows swing the lip into the plane of the surface under it: a plane is
   fitted to the lip samples (a second fit drops samples the lip cannot reach anyway).
3. Conformation. The lip is a narrow band, stiff across its width: at each angle it rests on
   the highest surface across its width, ``h_top(s)`` (arc length s). Pressed by the vacuum
   it sinks as low as it can, but it bends along the ring by at most the slope
   ``k = tan(lip_slope)``: its profile is the lowest k-Lipschitz curve above the surface,
   ``L(s) = max_s' (h_top(s') - k |s - s'|)``. Its out-of-plane range (``L`` minus its
   best-fit plane, peak to peak) must stay within ``axial_compliance``.
4. Leak paths, each an air path from the chamber to the atmosphere:
   - CHANNEL: lip samples below ``L`` by more than ``fill`` (what the silicone fills) that
     connect the lip's inner edge to its outer edge (4-connected flood fill on the periodic
     (angle, radius) grid);
   - SEAM: the lip touches, or the chamber sees, another object than the target at the
     contact level (the seam between two parts lets air in);
   - THROUGH_HOLE: a chamber ray that misses, sees the background (id 0), or finds nothing
     within ``through_depth`` below the lip plane (open to whatever lies behind the part);
   - LIFTED_OFF: a chamber point higher than the lip plane by more than
     ``interior_clearance`` holds the lip off the surface.

The first failure found in the order MISS, NOT_CONFORMED, LIFTED_OFF, CHANNEL, SEAM,
THROUGH_HOLE is reported: a lip that cannot reach the surface has no leak path to rank.
Results converge as ``pitch`` shrinks; features narrower than about two pitches may be
missed. Surfaces more than ``cup.standoff`` above the contact plane are not seen (the rays
start there); the tool's collisions are Q_collision's business, not this model's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

import numpy as np
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from sim.errors import ConfigError
from sim.grasp import Grasps
from sim.suction.cup import CupSpec
from sim.suction.geometry import GROUND, SceneGeometry
from sim.suction.geometry import MISS as RAY_MISS

# verdicts (int8), the first found in this order is reported
OK, MISS, NOT_CONFORMED, LIFTED_OFF, CHANNEL, SEAM, THROUGH_HOLE = range(7)
REASONS: dict[int, str] = {
    OK: "ok",
    MISS: "no target surface under the lip",
    NOT_CONFORMED: "lip cannot conform (axial compliance exceeded)",
    LIFTED_OFF: "an interior feature lifts the lip off",
    CHANNEL: "channel under the lip",
    SEAM: "seam with another object",
    THROUGH_HOLE: "through-hole inside the cup",
}

#: Rays per SceneGeometry.cast call (about 100 MB of rays and hits): bounds the memory.
MAX_RAYS = 4_000_000


@dataclass(frozen=True)
class ReferenceConfig:
    """Settings of the reference lip model; lengths in m, angles in rad.

    ``None`` means "derived from the cup" (see :meth:`resolve`). Every value is checked on
    construction and raises :class:`ConfigError` naming the field.
    """

    #: Grid spacing of the height field. 0.2 mm: finer than the smallest feature a printed
    #: testboard holds (0.4 mm nozzle) and than both models under test (Sim-Suction's rings
    #: are r / 15 = 1-1.7 mm apart, DexNet has 8 points); ~22 k rays per 1.5 cm grasp,
    #: ~54 k per 2.5 cm grasp.
    pitch: float = 2e-4
    #: Radial width of the lip's contact band, centred on the cup radius. None: 0.1 r, at
    #: least 1 mm (a bellows lip seats on a band about a tenth of its radius wide).
    lip_width: float | None = None
    #: Gap the silicone fills when pressed. None: 1.2 % of the cup radius, 0.18 mm on the
    #: 1.5 cm cup: bellows cups seal on FDM prints whose layer steps are 0.1-0.2 mm, so the
    #: lip fills at least that; a much larger value would accept gaps air visibly flows
    #: through. It scales with the cup, as a larger cup's lip is thicker: a cup and a board
    #: scaled together keep their verdicts (with a fixed 0.15 mm, the 2.5 cm board's finest
    #: texture, c1, leaks; docs/testboard.md).
    fill: float | None = None
    #: How far the lip may deform out of its plane (peak to peak). None: 0.1 r, the height
    #: of a bellows lip's conical flare, which folds flat as the cup is pressed.
    axial_compliance: float | None = None
    #: How far an interior feature may rise above the lip plane before it touches the inside
    #: of the cup and holds the lip off. None: 0.1 r, the depth of the lip flare in front of
    #: the first bellows fold.
    interior_clearance: float | None = None
    #: Steepest slope the lip takes along the ring to follow a dip (tan of it is the slope
    #: per arc length). 0.25 rad (14 deg): about twice the bellows swing limit (pi/24), since
    #: the lip bends in the same folds as the swing plus its own thin edge. It only sets how
    #: far the lip bridges narrow dips: a groove with vertical walls deeper than ``fill``
    #: fails for any value (a channel in its corners, or the lip cannot dive that deep).
    lip_slope: float = 0.25
    #: Radial band sampled past the lip's outer edge that a channel must also cross to reach
    #: the atmosphere. 0: the outer edge opens to the air; raise it for a lip that rolls
    #: outward when pressed.
    margin: float = 0.0
    #: Angular samples of the lip grid. 720: arc steps of 0.13 mm (1.5 cm cup) and 0.22 mm
    #: (2.5 cm cup), about the pitch.
    n_angles: int = 720
    #: A chamber ray that finds no surface within this depth below the lip plane is open to
    #: whatever lies behind the part. 2 cm: deeper than the testboard's 1 cm plate and its
    #: pockets; a deeper hit is taken for the far side of a hollow part, not a pocket floor.
    through_depth: float = 0.02

    def __post_init__(self):
        # (low, high, whether the low bound is open) per float field; None allowed where
        # the field is derived from the cup
        bounds = {
            "pitch": (5e-5, 1e-3, False),
            "lip_width": (0.0, 0.05, True),
            "fill": (0.0, 2e-3, True),
            "axial_compliance": (0.0, 0.05, True),
            "interior_clearance": (0.0, 0.05, True),
            "lip_slope": (0.0, math.pi / 2, True),
            "margin": (0.0, 0.01, False),
            "through_depth": (0.0, 1.0, True),
        }
        optional = {"lip_width", "fill", "axial_compliance", "interior_clearance"}
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name == "n_angles":
                if isinstance(v, bool) or not isinstance(v, int | np.integer):
                    raise ConfigError(f"n_angles must be an integer, got {v!r}")
                if not 90 <= v <= 10_000:
                    raise ConfigError(f"n_angles must be in [90, 10000], got {v}")
                object.__setattr__(self, f.name, int(v))
                continue
            if v is None and f.name in optional:
                continue
            lo, hi, open_lo = bounds[f.name]
            if isinstance(v, bool) or not isinstance(v, int | float | np.integer | np.floating):
                raise ConfigError(f"{f.name} must be a number, got {v!r}")
            v = float(v)
            ok = math.isfinite(v) and (lo < v if open_lo else lo <= v) and v <= hi
            if f.name == "lip_slope":
                ok = ok and v < hi
            if not ok:
                left, right = "(" if open_lo else "[", ")" if f.name == "lip_slope" else "]"
                unit = "rad" if f.name == "lip_slope" else "m (lengths are in metres)"
                raise ConfigError(
                    f"{f.name} must be in {left}{lo:g}, {hi:g}{right} {unit}, got {v:g}"
                )
            object.__setattr__(self, f.name, v)

    def resolve(self, cup: CupSpec) -> tuple[float, float, float, float]:
        """(lip_width, fill, axial_compliance, interior_clearance) for ``cup``, in m."""
        r = cup.radius
        w = max(0.1 * r, 1e-3) if self.lip_width is None else self.lip_width
        if w >= r:
            raise ConfigError(
                f"lip_width {w:g} m must be smaller than the cup radius {r:g} m "
                "(the lip surrounds the chamber); give a narrower lip"
            )
        comp = 0.1 * r if self.axial_compliance is None else self.axial_compliance
        clear = 0.1 * r if self.interior_clearance is None else self.interior_clearance
        fill = 0.012 * r if self.fill is None else self.fill
        return w, fill, comp, clear


@dataclass(frozen=True)
class ReferenceResult:
    """Per-grasp verdicts of :func:`reference_seal`."""

    ok: np.ndarray  #: bool (M,)
    reason: np.ndarray  #: int8 (M,), a key of :data:`REASONS`
    #: float32 (M,) m: the largest gap straight across the lip (over angles, the smallest
    #: gap across the width); a radial channel leaks where it exceeds ``fill``.
    #: ``through_depth`` for a MISS
    gap: np.ndarray
    #: float32 (M,) m: out-of-plane range (peak to peak) the lip needs to follow the
    #: surface; ``through_depth`` for a MISS
    conform: np.ndarray
    #: float32 (M,) rad from the major axis toward the minor one: where the channel leaves
    #: the chamber, where the seam or the lip's largest deflection is, or where the hole /
    #: lifting point is; NaN for OK and MISS
    leak_angle: np.ndarray


@dataclass(frozen=True)
class _Layout:
    """Sample offsets under one cup, shared by every grasp."""

    offsets: np.ndarray  #: (K, 2) in-plane (major, minor) offsets, lip grid first, m
    theta: np.ndarray  #: (n_angles,) lip angles, rad
    rho: np.ndarray  #: (n_rad,) lip radii, inner edge first, m
    band: np.ndarray  #: bool (n_rad,): radii inside the lip's contact band
    chamber_xy: np.ndarray  #: (K_ch, 2) chamber offsets, m


def _layout(cup: CupSpec, cfg: ReferenceConfig, lip_width: float) -> _Layout:
    r, p = cup.radius, cfg.pitch
    r_in, r_band, r_out = r - lip_width / 2, r + lip_width / 2, r + lip_width / 2 + cfg.margin
    n_rad = max(2, math.ceil((r_out - r_in) / p - 1e-9) + 1)
    rho = np.linspace(r_in, r_out, n_rad)
    theta = 2 * np.pi * np.arange(cfg.n_angles) / cfg.n_angles
    lip = np.stack(
        [np.cos(theta)[:, None] * rho[None, :], np.sin(theta)[:, None] * rho[None, :]], axis=2
    ).reshape(-1, 2)
    n = math.ceil(r_in / p)
    g = p * np.arange(-n, n + 1)
    gx, gy = np.meshgrid(g, g, indexing="ij")
    inside = gx * gx + gy * gy < (r_in - 0.5 * p) ** 2  # stay clear of the lip's first row
    chamber = np.stack([gx[inside], gy[inside]], axis=1)
    return _Layout(np.concatenate([lip, chamber]), theta, rho, rho <= r_band + 1e-12, chamber)


def reference_seal(
    geom: SceneGeometry,
    grasps: Grasps,
    cup: CupSpec,
    cfg: ReferenceConfig = ReferenceConfig(),
    *,
    max_rays: int = MAX_RAYS,
) -> ReferenceResult:
    """Judge each grasp's seal with the reference lip model (see the module docstring).

    Grasps are cast in batches of at most ``max_rays`` rays (one cup's worth at least) per
    :meth:`SceneGeometry.cast_rays` call; results do not depend on the batching."""
    m = len(grasps)
    if m == 0:
        e = np.zeros(0, np.float32)
        return ReferenceResult(np.zeros(0, bool), np.zeros(0, np.int8), e, e, e)
    if np.any(grasps.object_id < 1):
        raise ConfigError(
            "grasp object ids must be >= 1 (0 is the ground/background): "
            "give the id of the object each grasp targets"
        )
    lip_width, fill, comp, clear = cfg.resolve(cup)
    cfg = replace(cfg, fill=fill)  # the chunks read the resolved gap
    lay = _layout(cup, cfg, lip_width)
    per = max(1, int(max_rays) // len(lay.offsets))
    parts = [
        _judge_chunk(geom, grasps.subset(slice(i, i + per)), cup, cfg, lay, comp, clear)
        for i in range(0, m, per)
    ]
    reason, gap, conform, angle = (np.concatenate(x) for x in zip(*parts, strict=True))
    return ReferenceResult(reason == OK, reason, gap, conform, angle)


def _cast_heights(
    geom: SceneGeometry, grasps: Grasps, offsets: np.ndarray, standoff: float
) -> tuple[np.ndarray, np.ndarray]:
    """(M, K) float64 heights toward the cup above each contact plane (-inf: miss) and
    (M, K) int32 hit ids, for rays along the approach from ``standoff`` behind it."""
    m, k = len(grasps), len(offsets)
    rot = grasps.rotation
    origin = grasps.position - standoff * rot[:, :, 0]
    ox, oy = offsets[None, :, 0], offsets[None, :, 1]
    rays = np.empty((m, k, 6), np.float32)
    for c in range(3):  # elementwise per coordinate: no BLAS threads competing with Embree
        rays[:, :, c] = origin[:, c, None] + rot[:, c, 1, None] * ox + rot[:, c, 2, None] * oy
        rays[:, :, 3 + c] = rot[:, c, 0, None]
    hits = geom.cast_rays(rays.reshape(-1, 6))
    return standoff - hits.t.reshape(m, k).astype(np.float64), hits.ids.reshape(m, k)


def _plane_fit(xy: np.ndarray, h: np.ndarray, w: np.ndarray) -> np.ndarray:
    """(M, 3) coefficients (a, b, c) of the weighted least-squares planes h = a x + b y + c.

    ``xy`` (K, 2) shared sample positions, ``h`` and ``w`` (M, K). Normal equations solved
    by Cramer's rule: elementwise numpy, no BLAS/LAPACK threads competing with Embree."""
    phi = (xy[:, 0], xy[:, 1], np.ones(len(xy)))
    wf = w.astype(np.float64)
    hw = np.where(w, h, 0.0)
    a = np.empty((len(h), 3, 3))
    for i in range(3):
        for j in range(i, 3):
            a[:, i, j] = a[:, j, i] = (wf * (phi[i] * phi[j])[None, :]).sum(axis=1)
    b = np.stack([(hw * p[None, :]).sum(axis=1) for p in phi], axis=1)
    # a grasp with no usable sample (a MISS) gets the contact plane, not a singular system
    scale = np.array([np.mean(xy[:, 0] ** 2) + 1e-12, np.mean(xy[:, 1] ** 2) + 1e-12, 1.0])
    a += 1e-9 * np.maximum(wf.sum(axis=1), 1.0)[:, None, None] * np.diag(scale)
    cols = [a[:, :, 0], a[:, :, 1], a[:, :, 2]]

    def det(c0, c1, c2):
        return np.sum(c0 * np.cross(c1, c2), axis=1)

    full = det(*cols)
    return np.stack(
        [det(*(b if k == i else cols[k] for k in range(3))) / full for i in range(3)], axis=1
    )


def _plane_at(xy: np.ndarray, plane: np.ndarray) -> np.ndarray:
    """(M, K) heights of the (M, 3) ``plane`` coefficients at the (K, 2) offsets ``xy``."""
    return (
        xy[None, :, 0] * plane[:, 0, None] + xy[None, :, 1] * plane[:, 1, None] + plane[:, 2, None]
    )


def _slope_envelope(h: np.ndarray, step: float) -> np.ndarray:
    """(M, n) lowest periodic profile above ``h`` (M, n) whose change per sample is at most
    ``step``: max_j (h_j - step * circular |i - j|), by two running maxima over three turns."""
    n = h.shape[1]
    ext = np.concatenate([h, h, h], axis=1)
    ramp = step * np.arange(3 * n, dtype=np.float64)
    fwd = np.maximum.accumulate(ext + ramp, axis=1) - ramp
    bwd = np.maximum.accumulate((ext - ramp)[:, ::-1], axis=1)[:, ::-1] + ramp
    return np.maximum(fwd, bwd)[:, n : 2 * n]


def _channels(gapped: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Where 4-connected runs of gapped lip samples (periodic in angle) cross the lip.

    ``gapped`` (M, n_angles, n_rad), inner edge first. Returns bool (M, n_angles): inner-edge
    samples from which such a run reaches the outer edge, and int (M, n_angles): the run
    (component id) of each inner-edge sample, -1 where not gapped."""
    structure = np.zeros((3, 3, 3), bool)
    structure[1] = ndimage.generate_binary_structure(2, 1)  # never across grasps
    lab, n_lab = ndimage.label(gapped, structure=structure)
    # close the ring: components meeting across angle 0 / 2 pi are one
    first, last = lab[:, 0, :], lab[:, -1, :]
    both = (first > 0) & (last > 0)
    graph = coo_matrix(
        (np.ones(int(both.sum())), (first[both], last[both])), shape=(n_lab + 1, n_lab + 1)
    )
    _, comp = connected_components(graph, directed=False)
    inner, outer = lab[:, :, 0], lab[:, :, -1]
    reaches_out = np.zeros(comp.max() + 1, bool)
    reaches_out[comp[outer[outer > 0]]] = True
    run = np.where(inner > 0, comp[inner], -1)
    return (inner > 0) & reaches_out[comp[inner]], run


def _channel_angle(at: np.ndarray, run: np.ndarray, gap: np.ndarray, theta: np.ndarray):
    """(M,) middle (circular mean) of where the channel with the widest inner-edge gap
    leaves the chamber; NaN without a channel."""
    idx = np.argmax(np.where(at, gap, -np.inf), axis=1)
    mine = at & (run == run[np.arange(len(run)), idx][:, None])
    ang = np.arctan2(
        np.where(mine, np.sin(theta), 0).sum(1), np.where(mine, np.cos(theta), 0).sum(1)
    )
    return np.where(at.any(axis=1), ang, np.nan)


def _angle_of(mask: np.ndarray, score: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """(M,) the angle of the highest-``score`` sample of each row of ``mask`` (NaN if none)."""
    idx = np.argmax(np.where(mask, score, -np.inf), axis=1)
    return np.where(mask.any(axis=1), angles[idx], np.nan)


def _judge_chunk(geom, grasps, cup, cfg, lay, comp, clear):
    """(reason, gap, conform, leak_angle) of one batch of grasps, cast in one call."""
    m, n_ang, n_rad = len(grasps), len(lay.theta), len(lay.rho)
    h, ids = _cast_heights(geom, grasps, lay.offsets, cup.standoff)
    n_lip = n_ang * n_rad
    lip_xy, ch_xy = lay.offsets[:n_lip], lay.chamber_xy
    tgt = grasps.object_id[:, None]
    depth = cfg.through_depth
    # nothing deeper than the through depth matters to the lip: clip, keeps fits finite
    h_lip = np.maximum(h[:, :n_lip], -depth)
    id_lip = ids[:, :n_lip]
    band = np.broadcast_to(lay.band[None, :], (n_ang, n_rad)).reshape(-1)

    on_target = band[None, :] & (id_lip == tgt) & (h[:, :n_lip] >= -depth)
    miss = ~on_target.any(axis=1)

    # the bellows swing the lip into the surface's plane; samples the lip cannot reach
    # (further than its compliance from a first fit) would only tilt that plane
    usable = band[None, :] & (h[:, :n_lip] > -depth)
    plane = _plane_fit(lip_xy, h_lip, usable)
    res = h_lip - _plane_at(lip_xy, plane)
    near = usable & (np.abs(res) <= comp)
    refit = near.sum(axis=1) >= 0.5 * usable.sum(axis=1)
    plane = np.where(refit[:, None], _plane_fit(lip_xy, h_lip, near), plane)
    d = (h_lip - _plane_at(lip_xy, plane)).reshape(m, n_ang, n_rad)

    # the lip, stiff across its width, rests on the highest surface there and sinks along
    # the ring as far as its slope allows
    h_top = np.where(lay.band[None, None, :], d, -np.inf).max(axis=2)
    arc = 2 * np.pi * cup.radius / n_ang
    lip = _slope_envelope(h_top, math.tan(cfg.lip_slope) * arc)
    cos, sin = np.cos(lay.theta), np.sin(lay.theta)
    c0 = lip.mean(axis=1)
    c1, s1 = 2 * (lip * cos).sum(axis=1) / n_ang, 2 * (lip * sin).sum(axis=1) / n_ang
    bent = lip - c0[:, None] - c1[:, None] * cos - s1[:, None] * sin
    conform = bent.max(axis=1) - bent.min(axis=1)
    not_conformed = conform > comp

    gap = lip[:, :, None] - d  # (M, n_ang, n_rad), >= 0 across the band
    channel_at, run = _channels(gap > cfg.fill)
    channel = channel_at.any(axis=1)
    gap_across = np.clip(gap.min(axis=2).max(axis=1), 0.0, None)

    touching = (gap <= cfg.fill) & lay.band[None, None, :]
    id3 = id_lip.reshape(m, n_ang, n_rad)
    other_at = (touching & (id3 != tgt[:, :, None]) & (id3 != RAY_MISS)).any(axis=2)
    target_at = (touching & (id3 == tgt[:, :, None])).any(axis=2)
    # where the lip's contact passes from the target to another object: the seam
    crossing = other_at & (target_at | np.roll(target_at, 1, 1) | np.roll(target_at, -1, 1))

    # chamber heights above the lip's own plane (the surface plane plus the lip's fit)
    rel = (
        h[:, n_lip:]
        - _plane_at(ch_xy, plane)
        - c0[:, None]
        - (ch_xy[None, :, 0] * c1[:, None] + ch_xy[None, :, 1] * s1[:, None]) / cup.radius
    )
    id_ch = ids[:, n_lip:]
    open_ = (id_ch <= GROUND) | (rel < -depth)  # RAY_MISS is -1, below GROUND
    seam_ch = (id_ch != tgt) & ~open_
    lifted_at = rel > clear

    ch_ang = np.arctan2(ch_xy[:, 1], ch_xy[:, 0])
    seam = other_at.any(axis=1) | seam_ch.any(axis=1)
    seam_angle = _angle_of(crossing, np.zeros(crossing.shape), lay.theta)
    for mask, ang in ((other_at, lay.theta), (seam_ch, ch_ang)):  # the lip off the target
        seam_angle = np.where(
            np.isnan(seam_angle), _angle_of(mask, np.zeros(mask.shape), ang), seam_angle
        )
    angle = np.full(m, np.nan)
    # from the last-ranked verdict to the first, so the first one found wins
    verdicts = [
        (THROUGH_HOLE, open_.any(axis=1), _angle_of(open_, -rel, ch_ang)),
        (SEAM, seam, seam_angle),
        (CHANNEL, channel, _channel_angle(channel_at, run, gap[:, :, 0], lay.theta)),
        (LIFTED_OFF, lifted_at.any(axis=1), _angle_of(lifted_at, rel, ch_ang)),
        (
            NOT_CONFORMED,
            not_conformed,
            _angle_of(np.ones_like(bent, bool), np.abs(bent), lay.theta),
        ),
        (MISS, miss, np.full(m, np.nan)),
    ]
    reason = np.full(m, OK, np.int8)
    for code, hit, where in verdicts:
        reason[hit] = code
        angle[hit] = where[hit]
    gap_across = np.where(miss, depth, gap_across)
    conform = np.where(miss, depth, conform)
    return (
        reason,
        gap_across.astype(np.float32),
        conform.astype(np.float32),
        angle.astype(np.float32),
    )
