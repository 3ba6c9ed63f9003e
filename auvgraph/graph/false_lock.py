"""The DVL false-lock rule: is a run of valid bottom-track pings a lock on the ground or on the water?

A false lock (the beams lock onto a scattering layer in the water) reads about the
water-relative velocity, v_ground − c (thesis eq 3.1), and an "altitude" above
that layer. A true lock reads the ground velocity and the altitude above the
seabed. The two hypotheses, T (true lock) and F (false lock), are weighed per
*segment*: a run of valid pings without a gap, cut where the implied seabed depth
(depth + altitude) or the velocity jumps (a lock that moves from one target to
another). Each piece of evidence is a log-likelihood ratio ln p(data | F) / p(data | T)
(positive: favours F), computed from the segment's pings as a whole (persistence:
the evidence of a run, not of one ping):

1. **Velocity** (:func:`velocity_llr`), on the horizontal components of the
   segment's weighted mean of δ = bottom track − water-relative velocity. Under F,
   δ ≈ 0 (σ ``dvl_gate_layer_sigma_mps`` for the layer moving with the water near
   the vehicle); under T, δ = c, the current at that depth. The water-relative
   velocity is the DVL's own water track at the same pings when the segment has
   at least three (independent of the smoother and the model), else the
   smoother's prediction without DVL (V̂ − Ĉ, with the model's error as its
   covariance). The current under T is the smoother's prediction Ĉ, with its
   marginal covariance inflated by what the current could be at that depth (σ_q:
   ``dvl_gate_current_spread`` × the RMS difference between Ĉ there and the
   current of every layer the mission visits, at least
   ``dvl_gate_current_floor_mps``), mixed with a broad alternative (weight
   ``dvl_gate_current_surprise``, σ ``dvl_gate_current_broad`` × the mission's
   speed envelope): a current the smoother did not foresee (a deep current that
   opposes the one above) still explains a true lock.
2. **Altitude** (:func:`altitude_llr`): the seabed lies below every depth the
   vehicle reaches and below every other lock's implied seabed, up to a slope
   ``dvl_gate_seabed_slope`` times the horizontal distance. A segment whose implied
   seabed lies above that bound by Δ > 0 (the median over its pings, less three
   altitude sigmas) has ln LR = ½ (Δ / ``dvl_gate_seabed_sigma_m``)². Likewise a
   segment whose implied seabed slopes along its own track more steeply than the
   bound (:func:`slope_llr`: an echo at a fixed range that follows the vehicle
   down). The largest of these is the altitude evidence.
3. **Persistence** (:func:`persistence_llr`): a seabed, once in range, keeps
   answering while the vehicle stays within the DVL's range of it. Each ping
   flagged invalid within ``dvl_gate_persistence_s`` of the segment while its
   implied seabed would be in range (allowing for the slope) counts
   ln(1 / ``dvl_gate_dropout_probability``).

Each term is clipped to ±``dvl_gate_evidence_cap`` (no single cue may overrule
all others without limit) and the segment's pings are rejected when the sum
exceeds ln ``dvl_gate_likelihood_ratio``. Other locks (2.) are references while
they are not rejected themselves, and since two disagreeing locks cannot tell which
of them is false, that term is worth at most the threshold: it decides only with
another cue leaning the same way. The rule is iterated until no decision changes.

The batch gate (:func:`auvgraph.graph.smoother.dvl_false_lock_gate`) feeds it every
valid ping with the smoother's prediction without DVL and the whole mission's
depths; the navigator feeds the pings of the current run so far with its own
causal prediction and the depths so far (causal: the altitude and persistence
evidence a later descent would bring are not available onboard).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np

from auvgraph.graph.keyframes import run_labels

#: Ln of 2π, for the Gaussian log densities.
_LOG_2PI = float(np.log(2.0 * np.pi))


@dataclass
class Pings:
    """The valid pings to judge, with what the rest of the mission predicts for each.

    NED frame; (N,3) vectors and (N,3,3) covariances. ``water`` is NaN where no
    water-track ping was taken with it; ``bottom`` (depth + altitude) NaN where the
    altitude is missing; ``model_cov`` NaN without a model."""

    t: np.ndarray
    velocity: np.ndarray           # bottom track rotated to NED
    velocity_cov: np.ndarray       # its noise (DVL σ, inflated for the shift to the keyframe)
    bottom: np.ndarray             # implied seabed depth (m)
    position: np.ndarray           # (N,2) horizontal position (m), the smoother's estimate
    water: np.ndarray              # water track rotated to NED (NaN: none)
    water_cov: np.ndarray
    v_hat: np.ndarray              # predicted ground velocity without DVL
    v_cov: np.ndarray
    c_hat: np.ndarray              # predicted current at the ping's layer
    c_cov: np.ndarray
    model_cov: np.ndarray          # covariance of the predicted water-relative velocity V̂ − Ĉ
    current_spread: np.ndarray     # (N,) σ_q before the floor: RMS |Ĉ − Ĉ_layer| over the visited layers
    tested: np.ndarray | None = None   # (N,) bool: judged (None: all)
    bottom_sigma: np.ndarray | None = None  # (N,) 1-σ of ``bottom`` (None: ``dvl_gate_altitude_sigma_m``)

    def bottom_sigmas(self, checks) -> np.ndarray:
        """(N,) 1-σ of the implied seabed: the altitude's, with the depth sensor's where given."""
        alt = np.full(len(self.t), checks.dvl_gate_altitude_sigma_m)
        return alt if self.bottom_sigma is None else np.hypot(alt, np.asarray(self.bottom_sigma, dtype=float))

    def __len__(self) -> int:
        return len(self.t)


@dataclass
class SeabedBounds:
    """What bounds the seabed from above: the vehicle's own depths (positions (M,2),
    depths (M,)) and the pings flagged invalid (times, positions, depths) for the
    persistence test; ``max_range``/``min_range`` the DVL's range (m)."""

    position: np.ndarray
    depth: np.ndarray
    invalid_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    invalid_position: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    invalid_depth: np.ndarray = field(default_factory=lambda: np.zeros(0))
    max_range: float = np.inf
    min_range: float = 0.5


@dataclass
class Verdict:
    """Per ping: rejected, segment label; per segment: the evidence (ln LR) and its total."""

    rejected: np.ndarray
    segment: np.ndarray
    evidence: list[dict]


def segments(t: np.ndarray, bottom: np.ndarray, velocity: np.ndarray, checks,
             bottom_sigma: np.ndarray | None = None) -> np.ndarray:
    """(N,) segment label: lock runs (gap ≤ max(5 s, 3 median intervals)) cut where the
    implied seabed or the horizontal velocity jumps between consecutive pings.

    Seabed jump tolerance: slope × the distance run + 1 m + 3 σ of the difference
    (``bottom_sigma``, the implied seabed's 1-σ, default the altitude σ); velocity:
    0.5 m/s² × Δt + 0.1 m/s (a lock moving between ground and water changes the
    velocity by the current)."""
    n = t.size
    if n == 0:
        return np.zeros(0, int)
    step = float(np.median(np.diff(t))) if n > 1 else 1.0
    run = run_labels(t, max(5.0, 3.0 * step))
    if n == 1:
        return run
    dt = np.diff(t)
    dist = np.linalg.norm(velocity[1:, :2], axis=1) * dt
    db = np.diff(bottom)
    sig = np.full(n, checks.dvl_gate_altitude_sigma_m) if bottom_sigma is None else np.asarray(bottom_sigma)
    tol_b = checks.dvl_gate_seabed_slope * dist + 1.0 + 3.0 * np.hypot(sig[1:], sig[:-1])
    # a jump, not a trend: the step also stands out from its neighbours' steps (an echo
    # at a fixed range moves its implied seabed down with the vehicle at every ping)
    padded = np.pad(db, 2, constant_values=np.nan)
    around = np.stack([padded[0:-4], padded[1:-3], padded[3:-1], padded[4:]])
    with warnings.catch_warnings():   # an all-NaN neighbourhood (a run of two pings) has no trend
        warnings.simplefilter("ignore", RuntimeWarning)
        trend = np.nanmedian(around, axis=0)
    jump_b = np.isfinite(db) & (np.abs(db) > tol_b) & (np.abs(db - np.nan_to_num(trend)) > tol_b)
    dv = np.linalg.norm(np.diff(velocity[:, :2], axis=0), axis=1)
    jump_v = dv > 0.1 + 0.5 * dt
    cut = np.diff(run) > 0
    return np.concatenate([[0], np.cumsum(cut | jump_b | jump_v)])


def _log_normal(x: np.ndarray, mean: np.ndarray, cov: np.ndarray) -> float:
    e = x - mean
    sign, logdet = np.linalg.slogdet(cov)
    if sign <= 0:
        return -np.inf
    return float(-0.5 * (e @ np.linalg.solve(cov, e) + logdet + e.size * _LOG_2PI))


def _weighted_mean(delta: np.ndarray, white: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Information-weighted mean of (n,2) ``delta`` with (n,2,2) white noise; (mean, its cov, weights)."""
    info = np.linalg.inv(white)
    cov = np.linalg.inv(info.sum(axis=0))
    mean = cov @ np.einsum("kij,kj->i", info, delta)
    return mean, cov, info


def velocity_llr(p: Pings, sel: np.ndarray, checks, broad_sigma: float) -> tuple[float, dict]:
    """ln p(F)/p(T) of the segment's pings ``sel`` from their velocities (see the module docstring).

    Two estimates of δ = bottom track − water-relative velocity (horizontal, the
    segment's mean) are combined by their information: against the water track
    (white noise, pings with a water-track ping) and against the prediction without
    DVL (V̂ − Ĉ, whose error is the model's, shared by the segment's pings)."""
    h = slice(0, 2)
    y = p.velocity[sel][:, h]
    ycov = p.velocity_cov[sel][:, h, h]
    estimates, sources = [], []
    wt = np.all(np.isfinite(p.water[sel]), axis=1)
    if int(wt.sum()) >= 3:
        m, cov, _ = _weighted_mean(y[wt] - p.water[sel][wt][:, h], ycov[wt] + p.water_cov[sel][wt][:, h, h])
        estimates.append((m, cov))
        sources.append("water track")
    mcov = p.model_cov[sel][:, h, h]
    pred = p.v_hat[sel][:, h] - p.c_hat[sel][:, h]
    if np.all(np.isfinite(mcov)) and np.all(np.isfinite(pred)) or not estimates:
        shared = (np.mean(mcov, axis=0) if np.all(np.isfinite(mcov))
                  else np.mean(p.v_cov[sel][:, h, h] + p.c_cov[sel][:, h, h], axis=0))
        m, cov, _ = _weighted_mean(y - pred, ycov)
        if np.all(np.isfinite(m)) and np.all(np.isfinite(shared)):
            estimates.append((m, cov + shared))
            sources.append("model prediction")
    c_mean = np.mean(p.c_hat[sel][:, h], axis=0)
    c_cov = np.mean(p.c_cov[sel][:, h, h], axis=0)
    if not estimates or not (np.all(np.isfinite(c_mean)) and np.all(np.isfinite(c_cov))):
        return 0.0, {"velocity_source": "untestable"}
    info = sum(np.linalg.inv(c) for _, c in estimates)
    cov = np.linalg.inv(info)
    mean = cov @ sum(np.linalg.solve(c, m) for m, c in estimates)
    spread = float(np.sqrt(np.mean(p.current_spread[sel] ** 2)))
    sigma_q = max(checks.dvl_gate_current_floor_mps, checks.dvl_gate_current_spread * spread)
    eye = np.eye(2)
    log_f = _log_normal(mean, np.zeros(2), cov + checks.dvl_gate_layer_sigma_mps ** 2 * eye)
    eps = checks.dvl_gate_current_surprise
    log_t = np.logaddexp(np.log1p(-eps) + _log_normal(mean, c_mean, cov + c_cov + sigma_q ** 2 * eye),
                         np.log(eps) + _log_normal(mean, np.zeros(2), cov + c_cov + broad_sigma ** 2 * eye))
    return float(log_f - log_t), {"velocity_source": " and ".join(sources),
                                  "bottom_minus_water": [round(float(x), 3) for x in mean],
                                  "current_predicted": [round(float(x), 3) for x in c_mean],
                                  "current_sigma": round(sigma_q, 3)}


def _seabed_floor(position: np.ndarray, ref_position: np.ndarray, ref_depth: np.ndarray, slope: float,
                  chunk: int = 256) -> np.ndarray:
    """(N,) max over references of depth − slope × horizontal distance (−inf without any)."""
    out = np.full(len(position), -np.inf)
    if len(ref_depth) == 0:
        return out
    for a in range(0, len(position), chunk):
        d = np.linalg.norm(position[a:a + chunk, None, :] - ref_position[None, :, :], axis=2)
        out[a:a + chunk] = np.max(ref_depth[None, :] - slope * d, axis=1)
    return out


def altitude_llr(bottom: np.ndarray, position: np.ndarray, ref_position: np.ndarray, ref_depth: np.ndarray,
                 checks, sigma: float | None = None) -> tuple[float, float]:
    """(ln p(F)/p(T), violation Δ in m) of a segment's implied seabed against the references
    (Δ less three ``sigma``, the implied seabed's 1-σ, default the altitude σ)."""
    ok = np.isfinite(bottom)
    if not ok.any() or len(ref_depth) == 0:
        return 0.0, float("nan")
    sigma = checks.dvl_gate_altitude_sigma_m if sigma is None else sigma
    floor = _seabed_floor(position[ok], ref_position, ref_depth, checks.dvl_gate_seabed_slope)
    violation = float(np.median(floor - bottom[ok])) - 3.0 * sigma
    if violation <= 0.0:
        return 0.0, violation
    return 0.5 * (violation / checks.dvl_gate_seabed_sigma_m) ** 2, violation


def slope_llr(bottom: np.ndarray, position: np.ndarray, checks) -> tuple[float, float]:
    """(ln p(F)/p(T), fitted slope) of a segment whose implied seabed is steeper than
    ``dvl_gate_seabed_slope`` along its track (a layer that moves with the vehicle).

    Least-squares slope β̂ of the implied seabed against the distance along the
    segment, its σ from ``dvl_gate_seabed_sigma_m`` (the bed's roughness under the
    beams); ln LR = ½ ((|β̂| − slope) / σ_β)² beyond the bound. At least 5 pings over 10 m."""
    ok = np.isfinite(bottom)
    if int(ok.sum()) < 5:
        return 0.0, float("nan")
    pos = position[ok]
    x = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pos, axis=0), axis=1))])
    if x[-1] < 10.0:
        return 0.0, float("nan")
    xc = x - x.mean()
    beta = float(xc @ (bottom[ok] - bottom[ok].mean()) / (xc @ xc))
    excess = abs(beta) - checks.dvl_gate_seabed_slope
    if excess <= 0.0:
        return 0.0, beta
    sigma_beta = checks.dvl_gate_seabed_sigma_m / float(np.sqrt(xc @ xc))
    return 0.5 * (excess / sigma_beta) ** 2, beta


def persistence_llr(t: np.ndarray, bottom: np.ndarray, position: np.ndarray, bounds: SeabedBounds,
                    checks, sigma: float | None = None) -> tuple[float, int]:
    """(ln p(F)/p(T), count) from the invalid pings near the segment while its seabed would be in range."""
    ok = np.isfinite(bottom)
    if not ok.any() or bounds.invalid_t.size == 0 or not np.isfinite(bounds.max_range):
        return 0.0, 0
    b = float(np.median(bottom[ok]))
    near = ((bounds.invalid_t >= t[0] - checks.dvl_gate_persistence_s)
            & (bounds.invalid_t <= t[-1] + checks.dvl_gate_persistence_s))
    if not near.any():
        return 0.0, 0
    pos = bounds.invalid_position[near]
    dist = np.min(np.linalg.norm(pos[:, None, :] - position[ok][None, :, :], axis=2), axis=1)
    sigma = checks.dvl_gate_altitude_sigma_m if sigma is None else sigma
    spread = checks.dvl_gate_seabed_slope * dist + 3.0 * sigma
    alt_lo = b - spread - bounds.invalid_depth[near]
    alt_hi = b + spread - bounds.invalid_depth[near]
    in_range = (alt_lo > bounds.min_range + 1.0) & (alt_hi < 0.9 * bounds.max_range)
    n = int(in_range.sum())
    return n * float(np.log(1.0 / checks.dvl_gate_dropout_probability)), n


def judge(p: Pings, bounds: SeabedBounds, checks, broad_sigma: float) -> Verdict:
    """Segments, their evidence and the decision (see the module docstring)."""
    n = len(p)
    tested = np.ones(n, bool) if p.tested is None else np.asarray(p.tested, bool)
    bsig = p.bottom_sigmas(checks)
    seg = segments(p.t, p.bottom, p.velocity, checks, bsig)
    cap = checks.dvl_gate_evidence_cap
    threshold = float(np.log(checks.dvl_gate_likelihood_ratio))
    labels = [int(s) for s in np.unique(seg[tested])]
    fixed: dict[int, dict] = {}
    sigma_of: dict[int, float] = {}
    for s in labels:
        sel = (seg == s) & tested
        v, detail = velocity_llr(p, sel, checks, broad_sigma)
        sigma = sigma_of[s] = float(np.nanmedian(bsig[sel]))
        own, viol = altitude_llr(p.bottom[sel], p.position[sel], bounds.position, bounds.depth, checks, sigma)
        pers, n_inv = persistence_llr(p.t[sel], p.bottom[sel], p.position[sel], bounds, checks, sigma)
        steep, beta = slope_llr(p.bottom[sel], p.position[sel], checks)
        fixed[s] = dict(detail, t0=float(p.t[sel][0]), t1=float(p.t[sel][-1]), pings=int(sel.sum()),
                        velocity=float(np.clip(v, -cap, cap)), vehicle_depth=float(min(own, cap)),
                        vehicle_depth_violation_m=viol, seabed_slope=float(min(steep, cap)),
                        seabed_slope_fitted=beta, persistence=float(min(pers, cap)),
                        invalid_in_range=n_inv)
    # Every other lock not rejected bounds the seabed too (nothing echoes from below
    # the bed), but two locks that disagree cannot say which of them is false, so
    # that term alone is worth the threshold and no more; iterated until stable.
    evidence: dict[int, dict] = {}
    rejected_seg: set[int] = set()
    for _ in range(4):
        ref = ~np.isin(seg, sorted(rejected_seg)) & np.isfinite(p.bottom)
        for s in labels:
            sel = (seg == s) & tested
            other = ref & (seg != s)
            lock, viol = altitude_llr(p.bottom[sel], p.position[sel], p.position[other], p.bottom[other], checks,
                                      sigma_of[s])
            e = dict(fixed[s], other_locks=float(min(lock, threshold)), other_locks_violation_m=viol)
            e["altitude"] = max(e["vehicle_depth"], e["other_locks"], e["seabed_slope"])
            e["total"] = e["velocity"] + e["altitude"] + e["persistence"]
            e["rejected"] = bool(e["total"] > threshold)
            evidence[s] = e
        now = {s for s in labels if evidence[s]["rejected"]}
        if now == rejected_seg:
            break
        rejected_seg = now
    rejected = tested & np.isin(seg, sorted(rejected_seg))
    return Verdict(rejected=rejected, segment=seg, evidence=[evidence[s] for s in labels])


def reason(e: dict, against: str, likelihood_ratio: float) -> str:
    """The report line of one rejected segment: which evidence, how strong (ln LR each)."""
    parts = [f"velocity {e['velocity']:+.1f} ({e['velocity_source']}"
             + (f", bottom − water {e['bottom_minus_water']} m/s" if "bottom_minus_water" in e else "") + ")"]
    if e["altitude"] > 0 and e["seabed_slope"] >= max(e["vehicle_depth"], e["other_locks"]):
        parts.append(f"altitude {e['altitude']:+.1f} (the implied seabed slopes {e['seabed_slope_fitted']:.2f} "
                     "along the track, steeper than any bed allowed: it follows the vehicle)")
    elif e["altitude"] > 0:
        parts.append(f"altitude {e['altitude']:+.1f} (implied seabed "
                     f"{np.nanmax([e['vehicle_depth_violation_m'], e['other_locks_violation_m']]):.1f} m above "
                     "where the vehicle or another lock put it)")
    if e["persistence"] > 0:
        parts.append(f"persistence {e['persistence']:+.1f} ({e['invalid_in_range']} invalid pings while "
                     "that seabed was in range)")
    return (f"bottom track rejected as a false lock: {e['pings']} valid ping(s) read the water, not the "
            f"ground (against {against}); evidence ln LR {e['total']:.1f} > ln {likelihood_ratio:g}: "
            + ", ".join(parts))


def reports(verdict: Verdict, against: str, likelihood_ratio: float, stream: str = "dvl",
            merge_s: float = 5.0) -> list[dict]:
    """``rejected`` records: one per run of rejected segments (closer than ``merge_s`` merged),
    with the evidence of each segment in its reason."""
    out: list[dict] = []
    for e in sorted((e for e in verdict.evidence if e["rejected"]), key=lambda e: e["t0"]):
        text = reason(e, against, likelihood_ratio)
        if out and e["t0"] - out[-1]["t1"] <= merge_s:
            out[-1]["t1"] = max(out[-1]["t1"], e["t1"])
            out[-1]["reason"] += f"; then {text.split(': ', 1)[1]}"
        else:
            out.append({"stream": stream, "t0": e["t0"], "t1": e["t1"], "reason": text})
    return out


def stack(pings: list[dict]) -> Pings:
    """:class:`Pings` from one dict per ping (the navigator's run so far)."""
    return Pings(**{name: np.array([p[name] for p in pings], dtype=float)
                    for name in ("t", "velocity", "velocity_cov", "bottom", "position", "water", "water_cov",
                                 "v_hat", "v_cov", "c_hat", "c_cov", "model_cov", "current_spread", "bottom_sigma")
                    if name in pings[0]})
