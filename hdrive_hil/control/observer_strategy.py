"""The ``observer`` strategy: the model's anti-tilt feedforward, the shared axis loops on the
deflection-corrected carriage references, a skew axis, yaw damping and the Kalman observer's
differential disturbance as feedforward.

Per cycle (plain floats: everything else is prepared by :func:`antitilt_feedforward`)::

    i_y1 = C_y(ref_y1 - y1) + ff_y1'         ref_yi = plan Y + joint deflection e_i
    i_y2 = C_y(ref_y2 - y2) + ff_y2'         ff: the inverse dynamics per motor, led
    i_x  = C_x(ref_x - x)   + ff_x
    s    = (ref_y2 - y2 - (ref_y1 - y1)) / 2  deflection-corrected skew error
    u    = g kd_skew d yaw_rate               yaw damping, a differential current
         - (C_s(s) - C_y(s))                  skew axis instead of the pair's differential
         + LP((d_y2 - d_y1) / 2) / K_f        observer's differential disturbance
    (i_y1, i_y2) = clamp(i_y1 + u, i_y2 - u)

``ff_yi'`` is ``ff_yi`` corrected by the online fit of each Y motor's gain and Coulomb error
(:mod:`~hdrive_hil.control.adaptation`, ``adaptive_ff``), and ``d_yi`` is then what that fit
leaves of the observer's disturbance.

``C_y``, ``C_x`` are the shared tuning's axes (:func:`tune`), unchanged, so the comparison with
the baselines is fair; ``kd_skew`` is the derivative gain of the shared ``skew`` axis.  The
two Y loops act on the skew with ``C_y``; ``C_s - C_y`` replaces that by ``C_s``, the
``skew`` axis retuned to ``skew_bandwidth_hz`` (decoupled's, the same rule and notches):
in mean/skew coordinates the Y pair is then decoupled's two axes, with the model's
feedforward.  ``d_y1``, ``d_y2`` are the observer's disturbance forces on the Y motor axes
(what the model does not explain: on a real machine mostly the motor constants' mismatch,
docs/control.md, "Measured on the model"), low-passed at ``disturbance_lp_hz`` and fed back
differentially: a disturbance observer on the yaw.  Two details make the loops agree with the
feedforward instead of fighting it: the velocity reference passes through the same low-pass the axis
applies to the measured velocity (else every acceleration reads as a velocity error worth a
quarter of the feedforward), and the Y encoders are read at the centre of their count (they
floor: + half a count), so at rest both carriages settle on the same count edge instead of
anywhere within a count (the yaw floor).

The yaw estimate is the deflection-corrected encoder skew
``((y2 - ref_y2) - (y1 - ref_y1)) / 2 d`` and its rate from the encoder velocities; with
``observer=True`` (default) the Kalman observer (:mod:`hdrive_hil.observer`) runs beside,
fed the currents that acted during the cycle each measurement closes (those returned two
updates before), and its yaw is what :attr:`yaw_est_rad` reports; with
``yaw_from_observer=True`` its yaw rate also drives the damping (docs/control.md: not better).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from hdrive_hil.control import fastcycle
from hdrive_hil.control.adaptation import AdaptationTuning, FeedforwardAdaptation
from hdrive_hil.control.antitilt import Feedforward, antitilt_feedforward, prepare_discretisations
from hdrive_hil.control.axis import AxisController
from hdrive_hil.control.filters import Biquad, first_order_lowpass
from hdrive_hil.control.strategies import (
    Currents,
    Measurement,
    Strategy,
    _clamp,
    filtered_reference,
)
from hdrive_hil.control.trajectory import Plan
from hdrive_hil.control.tuning import (
    DEFAULT_BANDWIDTH_HZ,
    DEFAULT_SKEW_BANDWIDTH_HZ,
    MachineTuning,
    retune_axis,
)
from hdrive_hil.errors import ControlError
from hdrive_hil.model.params import HDriveParams
from hdrive_hil.observer import Observer

#: ``velocity_from_observer=None``: the drives' sampling jitter (rms) up to which the loops take
#: the Kalman filter's velocity; above it the drives' (docs/sensing.md, the jitter table: the
#: two are even at about 2-3 us).
MAX_SYNC_JITTER_FOR_FILTER_VELOCITY_S = 2.5e-6

__all__ = ["MAX_SYNC_JITTER_FOR_FILTER_VELOCITY_S", "ObserverStrategy"]


class ObserverStrategy(Strategy):
    """Anti-tilt feedforward from the model, skew axis, yaw damping, disturbance feedforward
    (see the module docstring).

    Parameters
    ----------
    bandwidth_hz, ff_lead_s
        As every strategy (the shared tuning; default lead of the bus path).
    antitilt : bool
        False switches the anti-tilt term off: the feedforward splits a rigid load equally
        (no differential force, no deflection difference), and there is no yaw feedback (no
        damping, skew axis or disturbance feedforward): the shared loops alone.
    yaw_damping : float
        Differential damping on the estimated yaw rate, in units of the ``skew`` axis's
        derivative gain.
    skew_bandwidth_hz : float or None
        Bandwidth of the skew axis that replaces the Y loops' differential action (``None``:
        keep the pair's ``C_y``).
    disturbance_ff : float
        Gain on the observer's low-passed differential disturbance (0: off).  Needs the
        observer, which then runs whatever ``observer`` says.
    disturbance_lp_hz : float
        Corner of the first-order low-pass on that disturbance.
    observer : bool
        Run the Kalman observer beside (its yaw is the recorded estimate).
    yaw_from_observer : bool
        Damp with the observer's yaw rate instead of the encoders'.
    adaptive_ff : bool
        Fit each Y motor's thrust-gain and Coulomb error during the run from the observer's
        disturbance forces and correct the feedforward with them
        (:mod:`~hdrive_hil.control.adaptation`); needs the observer and the anti-tilt term.
    velocity_from_observer : bool or None
        Take the axis loops' and the yaw damping's velocities from the Kalman filter's state
        instead of the drives' Encoder frames (``None``: when the controller's parameter file
        says the drives estimate their velocity from counts, ``sensing.estimator`` not
        ``ideal``, and sample within :data:`MAX_SYNC_JITTER_FOR_FILTER_VELOCITY_S` rms of
        their SYNC-locked grid, ``sensing.sync_jitter_s``: beyond that the filter's velocity,
        differentiated from jittered positions, is noisier than the drives' own;
        docs/sensing.md).  With such drives the filter also reads positions only.
    cogging : bool
        Compensate the model's cogging and thrust ripple in the feedforward.
    encoder_count_m : float, optional
        Encoder count; half of it is added to the Y encoders (0: read them as they come).
        Default: the machine's, ``params.drive.encoder_resolution_m`` of :meth:`prepare`.
    oversample : int
        Fine-grid points per cycle of the feedforward's inverse dynamics.
    """

    name = "observer"
    uses_estimate = True
    #: Yaw damping: the largest of 0.3, 0.5, 0.7, 1.0 that kept every standard move stable on
    #: the nominal plant and six 10 % perturbed ones (docs/control.md).
    DEFAULT_YAW_DAMPING = 1.0
    #: Skew axis: decoupled's bandwidth (the shared tuning's skew bandwidth).
    DEFAULT_SKEW_BANDWIDTH_HZ = DEFAULT_SKEW_BANDWIDTH_HZ
    #: Disturbance feedforward: full compensation, 20 Hz.  Both settled all 180 runs of
    #: 6 moves x 30 plants perturbed by 0.1, and so did gain 1.5 (yaw up to 40 urad against
    #: 26.5): gain 1 is the best with margin; a 10 Hz low-pass lags the jerk phase, 40 Hz
    #: passes more noise for no gain (docs/control.md).
    DEFAULT_DISTURBANCE_FF = 1.0
    DEFAULT_DISTURBANCE_LP_HZ = 20.0
    #: :meth:`retarget`: cycles of the old plan the new inverse starts before the splice.
    RETARGET_WINDOW_CYCLES = 100
    #: :meth:`retarget`: fine-grid points per cycle of the new inverse.
    RETARGET_OVERSAMPLE = 4

    def __init__(
        self,
        bandwidth_hz: float = DEFAULT_BANDWIDTH_HZ,
        ff_lead_s: float | None = None,
        *,
        antitilt: bool = True,
        yaw_damping: float = DEFAULT_YAW_DAMPING,
        observer: bool = True,
        yaw_from_observer: bool = False,
        cogging: bool = True,
        encoder_count_m: float | None = None,
        oversample: int = 20,
        skew_bandwidth_hz: float | None = DEFAULT_SKEW_BANDWIDTH_HZ,
        disturbance_ff: float = DEFAULT_DISTURBANCE_FF,
        disturbance_lp_hz: float = DEFAULT_DISTURBANCE_LP_HZ,
        velocity_from_observer: bool | None = None,
        adaptive_ff: bool = True,
    ) -> None:
        super().__init__(bandwidth_hz, ff_lead_s)
        self.adaptive_ff = adaptive_ff
        #: the Y motors' feedforward adaptation (with the observer), or None
        self.adapt: FeedforwardAdaptation | None = None
        self.velocity_from_observer = velocity_from_observer
        self._vel_from_obs = False
        if not (math.isfinite(yaw_damping) and yaw_damping >= 0):
            raise ControlError(f"observer: yaw_damping must be >= 0, got {yaw_damping}")
        if not (math.isfinite(disturbance_ff) and disturbance_ff >= 0):
            raise ControlError(f"observer: disturbance_ff must be >= 0, got {disturbance_ff}")
        for what, hz in (("skew_bandwidth_hz", skew_bandwidth_hz),
                         ("disturbance_lp_hz", disturbance_lp_hz)):  # fmt: skip
            if hz is not None and not (math.isfinite(hz) and hz > 0):
                raise ControlError(f"observer: {what} must be > 0, got {hz}")
        if encoder_count_m is not None and not (
            math.isfinite(encoder_count_m) and encoder_count_m >= 0
        ):
            raise ControlError(f"observer: encoder_count_m must be >= 0, got {encoder_count_m}")
        self.antitilt = antitilt
        self.yaw_damping = yaw_damping if antitilt else 0.0
        self.skew_bandwidth_hz = skew_bandwidth_hz if antitilt else None
        self.disturbance_ff = disturbance_ff if antitilt else 0.0
        self._made_disturbance_ff = self.disturbance_ff
        self._made_options: dict[str, Any] | None = None
        self.disturbance_lp_hz = disturbance_lp_hz
        self.use_observer = observer or yaw_from_observer or self.disturbance_ff > 0.0
        self.yaw_from_observer = yaw_from_observer
        self.cogging = cogging
        self.encoder_count_m = encoder_count_m
        self.half_count_m = 0.0 if encoder_count_m is None else 0.5 * encoder_count_m
        self.oversample = oversample
        #: the skew axis C_s and C_y on the skew (taken back out), or None
        self.skew: tuple[AxisController, AxisController] | None = None
        self.dlp: Biquad | None = None  # low-pass of the differential disturbance
        self.dist_scale = 0.0
        self.vskew_mps: list[float] = []
        self.ff: Feedforward | None = None
        self.ff_a: list[list[float]] = []
        self.vdef_mps: list[list[float]] = []
        self.observer: Observer | None = None
        self._applied = [0.0, 0.0, 0.0]  # what update(k - 2) returned: acted before meas k
        self._last: Currents = (0.0, 0.0, 0.0)  # what update(k - 1) returned
        self._started = False
        self._core: Any = None  # the C cycle (hdrive_hil.control.fastcycle), or None
        #: Each axis's LuGre bristle deflection where the last prepared plan ends: the next
        #: plan's start (the contact remembers the direction it last moved in; 0 at first)
        self.bristles_m: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def use_identified_model(self, identified: bool = True) -> None:
        """Without the feedforward adaptation (``adaptive_ff=False``), identified parameters
        drop the disturbance feedforward: the model now carries the forces it estimated, and
        what is left of the disturbance is its estimation noise and lag, which sets a floor of
        its own (docs/control.md, "Learning over repetitions").  With the adaptation nothing is
        dropped: the disturbance feedforward then acts only on what the adaptation's fit
        leaves, and the two together on an identified model went lower than the model alone,
        while dropping them made the learned trials lose to the adapted first run early in
        the move and the guard reject them (docs/control.md, "Adaptive feedforward").
        ``identified=False`` restores the gain the strategy was made with.  The
        gain in use is also written into :attr:`options`, so a run's settings rebuild the
        strategy as it ran (``replay``)."""
        if self._made_options is None:
            self._made_options = dict(self.options)
        if identified and not self.adaptive_ff:
            self.disturbance_ff = 0.0
            self.options = {**self._made_options, "disturbance_ff": 0.0}
        else:
            self.disturbance_ff = self._made_disturbance_ff
            self.options = dict(self._made_options)

    def prepare(self, plan: Plan, params: HDriveParams, dt_s: float) -> None:
        """The shared tuning, the anti-tilt inverse of ``plan``, the observer's gains."""
        if self.encoder_count_m is None:
            self.half_count_m = 0.5 * params.drive.encoder_resolution_m
        super().prepare(plan, params, dt_s)
        lead = self.lead_s
        ff = antitilt_feedforward(
            plan,
            params,
            lead_s=lead,
            oversample=self.oversample,
            antitilt=self.antitilt,
            cogging=self.cogging,
            bristles_m=self.bristles_m,
        )
        self.bristles_m = ff.bristles_end_m
        prepare_discretisations(params, dt_s / self.RETARGET_OVERSAMPLE)  # a stop's, ahead
        self.ff = ff
        self.ref_m = ff.ref_m.tolist()
        self.vdef_mps = ff.vref_mps.tolist()
        self.ff_a = ff.current_a.tolist()
        self._velocity_references()
        self.observer = None
        if self.use_observer:
            # positions only unless the sensing is the ideal comparison's (Observer's default)
            self.observer = Observer(params, dt_s)
            self.observer.prepare(plan)
        self.adapt = None
        if self.adaptive_ff and self.antitilt and self.observer is not None:
            tuning = AdaptationTuning()
            gates = [tuning.gate * max((abs(x) for x in row), default=0.0) for row in self.ff_a[:2]]
            self.adapt = FeedforwardAdaptation(
                (params.motor_y1.k_f_n_per_a, params.motor_y2.k_f_n_per_a),
                (gates[0], gates[1]),
                tuning,
            )
        sensing = params.sensing
        self._vel_from_obs = (
            not sensing.ideal and sensing.sync_jitter_s <= MAX_SYNC_JITTER_FOR_FILTER_VELOCITY_S
            if self.velocity_from_observer is None
            else self.velocity_from_observer
        ) and self.observer is not None
        self.reset()

    def _velocity_references(
        self, start: int = 0, previous: tuple[list[list[float]], list[float]] | None = None
    ) -> None:
        """The loops' velocity references: the deflection-corrected ones through each axis's
        velocity low-pass, from rest.  With ``previous`` (the axes' and the skew's references
        made before a retarget at ``start``) only ``start`` on is filtered again."""
        old_v, old_s = previous if previous is not None else ([None, None, None], None)
        self.vref_mps = [
            filtered_reference(row, c.tuning, start, old)
            for row, c, old in zip(self.vdef_mps, (self.c1, self.c2, self.cx), old_v, strict=True)
        ]
        if self.skew is not None:
            # only what the filter reads: from two samples before ``start`` (all without one)
            s0 = max(0, start - 2) if old_s is not None else 0
            vd0, vd1 = self.vdef_mps[0][s0:], self.vdef_mps[1][s0:]
            skew = filtered_reference(
                [0.5 * (b - a) for a, b in zip(vd0, vd1, strict=True)],
                self.skew[0].tuning,
                start - s0,
                None if old_s is None else old_s[s0:start],
            )
            self.vskew_mps = skew if old_s is None else old_s[:s0] + skew

    def retarget(self, plan: Plan, params: HDriveParams, dt_s: float, from_index: int) -> None:
        """Follow ``plan`` from ``from_index`` on (see :meth:`Strategy.retarget`), with the
        anti-tilt inverse of its new part: the observer, the loops and the filters go on.

        The inverse is computed on a window that starts :data:`RETARGET_WINDOW_CYCLES`
        before ``from_index`` (the joints' and the beam's responses to what came before have
        settled by then, as in a plan computed whole) on a coarser grid
        (:data:`RETARGET_OVERSAMPLE` points per cycle), so that a stop is ready within a few
        cycles' computation; before ``from_index`` everything stays as prepared.
        """
        old_ref, old_vdef, old_ff = self.ref_m, self.vdef_mps, self.ff_a
        old_vel = (self.vref_mps, self.vskew_mps)
        self.retire(old_ref, old_vdef, old_ff, *old_vel)
        super().retarget(plan, params, dt_s, from_index)
        j = max(0, min(from_index, plan.n - 1))
        w0 = max(0, j - self.RETARGET_WINDOW_CYCLES)
        window = dataclasses.replace(
            plan,
            pos_m=plan.pos_m[:, w0:],
            vel_mps=plan.vel_mps[:, w0:],
            acc_mps2=plan.acc_mps2[:, w0:],
            jerk_mps3=plan.jerk_mps3[:, w0:],
        )
        ff = antitilt_feedforward(
            window,
            params,
            lead_s=self.lead_s,
            oversample=self.RETARGET_OVERSAMPLE,
            antitilt=self.antitilt,
            cogging=self.cogging,
        )  # from relaxed bristles: in motion at the window's start, they settle within it
        self.bristles_m = ff.bristles_end_m
        cut = j - w0
        self.ref_m = [a[:j] + b for a, b in zip(old_ref, ff.ref_m[:, cut:].tolist(), strict=True)]
        self.vdef_mps = [
            a[:j] + b for a, b in zip(old_vdef, ff.vref_mps[:, cut:].tolist(), strict=True)
        ]
        self.ff_a = [a[:j] + b for a, b in zip(old_ff, ff.current_a[:, cut:].tolist(), strict=True)]
        self._velocity_references(j, old_vel)

    def build(self, tuning: MachineTuning) -> None:
        """Y1, Y2 with the ``y`` axis, X with ``x``; the yaw damping from ``skew``, the skew
        axis retuned from it, the disturbance low-pass."""
        self.c1 = AxisController(tuning.y)
        self.c2 = AxisController(tuning.y)
        self.cx = AxisController(tuning.x)
        self.lim = tuning.y.i_max_a
        self.half_span = 1.0 / (2.0 * tuning.joint_offset_m)
        self.damp = self.yaw_damping * tuning.skew.kd_a_s_per_m * tuning.joint_offset_m
        self.skew = None
        if self.skew_bandwidth_hz is not None:
            c_s = AxisController(retune_axis(tuning.skew, tuning.dt_s, self.skew_bandwidth_hz))
            self.skew = (c_s, AxisController(tuning.y))
        self.dlp = None
        if self.disturbance_ff > 0.0:
            self.dlp = Biquad(first_order_lowpass(self.disturbance_lp_hz, 1.0 / tuning.dt_s))
            self.dist_scale = self.disturbance_ff / tuning.y.k_f_n_per_a

    def reset(self) -> None:
        """Zero every controller; the observer restarts at the next measurement."""
        self.c1.reset()
        self.c2.reset()
        self.cx.reset()
        if self.skew is not None:
            self.skew[0].reset()
            self.skew[1].reset()
        if self.dlp is not None:
            self.dlp.reset()
        if self.adapt is not None:
            self.adapt.reset()
        self.yaw_est_rad = 0.0
        self._applied[:] = (0.0, 0.0, 0.0)
        self._last = (0.0, 0.0, 0.0)
        self._started = False
        self._core = fastcycle.build_core(self)

    @property
    def compiled(self) -> bool:
        """True if :meth:`update` runs in C (:mod:`hdrive_hil.control.fastcycle`)."""
        return self._core is not None

    def sync_state(self) -> None:
        """Write the C cycle's controller and filter state into the Python controllers
        (``c1``, ``c2``, ``cx``, ``skew``, ``dlp``), which the C cycle leaves as
        :meth:`reset` made them; nothing to do when :meth:`update` runs in Python."""
        if self._core is not None:
            fastcycle.store_state(self._core, self)

    def update(self, k: int, meas: Measurement) -> Currents:
        """Axis loops on the corrected references, feedforward, then the differential
        current: yaw damping, skew axis, disturbance feedforward."""
        i = self._index(k)
        core = self._core
        if core is not None:  # the same operations in C
            if not self._started:
                if self.observer is not None:
                    self.observer.reset(meas.pos_m)
                self._started = True
            out = core.update(k, i, self._applied, meas.pos_m, meas.vel_mps, self.ref_m,
                              self.vref_mps, self.ff_a, self.vdef_mps, self.vskew_mps)  # fmt: skip
            self.yaw_est_rad = core.yaw_est_rad
            self._applied[:] = self._last
            self._last = out
            return out
        r, v, f = self.ref_m, self.vref_mps, self.ff_a
        pm, pv = meas.pos_m, meas.vel_mps
        h = self.half_count_m
        p0, p1 = pm[0] + h, pm[1] + h
        r1, r2 = r[0][i], r[1][i]
        obs = self.observer
        est = None
        if obs is not None:
            if not self._started:
                obs.reset(pm)
                self._started = True
            est = obs.update(k, self._applied, pm, pv)
            self.yaw_est_rad = est.yaw_rad
            if self._vel_from_obs:
                st = est.state
                pv = [st.item(6), st.item(7), st.item(11)]
        vd = self.vdef_mps
        f0, f1 = f[0][i], f[1][i]
        ad = self.adapt
        e0 = e1 = 0.0
        if ad is not None and est is not None:
            dn, ca = est.disturbance_n, est.current_a
            f0, e0 = ad.step(0, dn[0], ca[0], f0, vd[0][i])
            f1, e1 = ad.step(1, dn[1], ca[1], f1, vd[1][i])
        i1 = self.c1.update(r1, v[0][i], f0, p0, pv[0])
        i2 = self.c2.update(r2, v[1][i], f1, p1, pv[1])
        ix = self.cx.update(r[2][i], v[2][i], f[2][i], pm[2], pv[2])
        hs = self.half_span
        yaw_rate = ((pv[1] - vd[1][i]) - (pv[0] - vd[0][i])) * hs
        if est is not None:
            if self.yaw_from_observer:
                yaw_rate = est.yaw_rate_radps
        else:
            self.yaw_est_rad = ((p1 - r2) - (p0 - r1)) * hs
        u = self.damp * yaw_rate
        skew = self.skew
        if skew is not None:
            sr, sm, svm = 0.5 * (r2 - r1), 0.5 * (p1 - p0), 0.5 * (pv[1] - pv[0])
            u -= skew[0].update(sr, self.vskew_mps[i], 0.0, sm, svm)
            u += skew[1].update(sr, 0.5 * (v[1][i] - v[0][i]), 0.0, sm, svm)
        dlp = self.dlp
        if dlp is not None and obs is not None:
            if ad is not None:
                u += self.dist_scale * dlp.update(0.5 * (e1 - e0))
            else:
                dn = obs.estimate.disturbance_n
                u += self.dist_scale * dlp.update(0.5 * (dn[1] - dn[0]))
        lim = self.lim
        out = (_clamp(i1 + u, lim), _clamp(i2 - u, lim), ix)
        self._applied[:] = self._last
        self._last = out
        return out

    def sent(self, currents: Currents) -> None:
        """The Kalman filter's next prediction uses the currents that really left."""
        self._last = (float(currents[0]), float(currents[1]), float(currents[2]))
