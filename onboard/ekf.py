"""Planar EKF fusing wheel odometry, the IMU and floor-code fixes, built on filterpy's ExtendedKalmanFilter.

State (9): [x_m, y_m, yaw_rad, vx_m_s, vy_m_s, yaw_rate_rad_s, gyro_bias_rad_s, accel_bias_x_m_s2,
accel_bias_y_m_s2]; position and yaw in the world frame, velocities and biases in the body frame. The
motion model is omnidirectional: a Mecanum vehicle slides sideways, so (unlike a differential-drive
model) nothing forces vy to zero.

The accelerometer drives the prediction of the body velocity, as PX4 EKF2 uses the IMU's delta velocity:
v' = v + (a - b_a - w x v) dt. Without an accelerometer sample the velocity is a random walk (constant
velocity). Wheel odometry then measures a velocity the IMU already predicts closely, which is what makes
wheel slip visible: an odometry innovation far outside its covariance (the wheels say one thing, the
gyro and accelerometer another) marks the odometry as slipping, and while it slips its covariance is
inflated so that the IMU carries the estimate. (Off the slippery patches the MX-1's odometry is within
5 mm/s of the truth at the 99th percentile; on oil it errs by up to 0.5 m/s.)
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, fields

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter
from numpy.linalg import _umath_linalg
from scipy.stats import chi2

from onboard.kinematics import wrap_angle_rad

STATE_DIM = 9
MARKER_RECOVERY_AFTER = 3  # consecutive gated-out floor-code fixes that mean the estimate drifted
X, Y, YAW, VX, VY, YAW_RATE, GYRO_BIAS, ACCEL_BIAS_X, ACCEL_BIAS_Y = range(STATE_DIM)

# Both measurement models are linear in the state: H is constant.
_H_ODOMETRY = np.zeros((3, STATE_DIM))
_H_ODOMETRY[0, VX] = _H_ODOMETRY[1, VY] = _H_ODOMETRY[2, YAW_RATE] = 1.0
_H_GYRO = np.zeros((1, STATE_DIM))
_H_GYRO[0, YAW_RATE] = _H_GYRO[0, GYRO_BIAS] = 1.0
_H_ODOMETRY_GYRO = np.vstack([_H_ODOMETRY, _H_GYRO])  # both of one instant, fused in one update
_H_POSE = np.zeros((3, STATE_DIM))  # an absolute fix from a floor code: x, y, yaw
_H_POSE[0, X] = _H_POSE[1, Y] = _H_POSE[2, YAW] = 1.0


def _solve(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """np.linalg.solve(a, b) for float64 a (n, n) and b (n,) or (n, k): the same LAPACK gesv gufunc, so
    the same bits, without the wrapper's checks and error-state context (8 of its 10 us on these 3 x 3
    and 4 x 4 systems, several times per estimation cycle). A result with a NaN (a singular or
    non-finite system) is computed again by np.linalg.solve, which raises as before (after numpy's
    invalid-value warning from the first try)."""
    r: np.ndarray = (_umath_linalg.solve1 if b.ndim == 1 else _umath_linalg.solve)(a, b, signature="dd->d")
    total = float(np.add.reduce(r, axis=None))
    if math.isnan(total):
        return np.linalg.solve(a, b)
    return r


@dataclass(frozen=True)
class EkfParams:
    # Process noise, continuous-time spectral densities (the values are their square roots).
    accel_noise_m_s2: float = 0.5  # drives the random walk of vx and vy
    yaw_accel_noise_rad_s2: float = 1.0  # drives the random walk of the yaw rate
    gyro_bias_walk_rad_s: float = 1e-4  # random walk of the gyro bias
    # Initial standard deviations.
    initial_position_std_m: float = 0.01
    initial_yaw_std_rad: float = 0.01
    initial_velocity_std_m_s: float = 0.05
    initial_bias_std_rad_s: float = 0.01
    # Measurement standard deviations.
    odometry_velocity_std_m_s: float = 0.01  # the MX-1's wheels off the patches: 2 mm/s RMS, 5 mm/s p99
    odometry_yaw_rate_std_rad_s: float = 0.05
    gyro_std_rad_s: float = 0.005
    # A floor-code fix: the reader's noise (2 mm, 5 mrad) and its timing (a read up to 10 ms old, 1 cm
    # at 1 m/s) together.
    marker_position_std_m: float = 0.01
    marker_yaw_std_rad: float = 0.01
    gate_sigma: float = 5.0  # innovation gate, in standard deviations of a 1-D measurement
    initial_yaw_rate_std_rad_s: float = 0.05
    # The accelerometer as the velocity prediction's input: the noise of one sample held over a period
    # (the sensor's 0.02 m/s^2 plus what a 100 Hz sample of a chassis on rollers misses).
    accel_input_std_m_s2: float = 0.05
    accel_bias_walk_m_s2: float = 1e-3  # random walk of each accelerometer bias
    initial_accel_bias_std_m_s2: float = 0.02
    # The estimate is held within the part's bias range (as PX4 EKF2's acc_bias_lim): a velocity change
    # the accelerometer did not see must not become a bias that drives the prediction away.
    accel_bias_limit_m_s2: float = 0.1
    # Slip detection: an odometry innovation beyond this (1-D sigma equivalent, 3-D chi-square as the
    # gate) marks slip; it lasts until the innovations have stayed inside for slip_hold_s; meanwhile
    # the odometry's variances are multiplied by slip_variance_factor.
    slip_gate_sigma: float = 3.5
    slip_hold_s: float = 0.3
    # A second test that a drifting prediction cannot fool: over slip_window_s, the change of the
    # odometry's velocity against the change the accelerometer integrates (off the patches: 9 mm/s at
    # most over 0.1 s, on oil a median of 8 mm/s and a tail to 0.1 m/s).
    slip_window_s: float = 0.1
    slip_delta_threshold_m_s: float = 0.01
    slip_variance_factor: float = 1e6  # std x 1000: the slipping wheels no longer pull the estimate
    # Slip that never ends means the prediction, not the wheels, has gone wrong: the velocity
    # uncertainty is then widened to the disagreement and the odometry trusted again.
    slip_max_s: float = 10.0  # on oil the MX-1 was seen to slip for 3 s at a stretch
    # A slip also ends when the vehicle is seen at rest: every wheel standing (within an encoder count per
    # wheel-loop period, ~6 mm/s at the rim) and the accelerometer quiet for slip_hold_s. A slide on
    # standing wheels decelerates at about mu g (5.9 m/s^2 on this floor), so wheels at zero and no
    # deceleration mean a standing chassis, and what still disagrees is the estimate's velocity: the
    # velocity uncertainty is widened to the disagreement, as after slip_max_s (the inertial navigation's
    # zero-velocity update); and no slip begins while the vehicle is seen at rest. Without it a quick
    # stop's skid left the estimate a few cm/s off the standing wheels and the odometry out for slip_max_s,
    # and the position was lost (decision 77).
    rest_speed_m_s: float = 0.01
    rest_yaw_rate_rad_s: float = 0.03
    rest_accel_m_s2: float = 0.5

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not (value > 0.0 and math.isfinite(value)):
                raise ValueError(f"EkfParams.{f.name} must be positive and finite, got {value}")


def gate_threshold(gate_sigma: float, dim: int) -> float:
    """Mahalanobis-squared threshold above which an innovation of `dim` components is rejected.

    For one component it is gate_sigma² (as PX4 EKF2: innov² / (gate² S) > 1). For n components the
    squared distance is chi-square with n degrees of freedom, so the threshold is the chi-square
    quantile with the same false-rejection probability as ±gate_sigma in 1-D (5 sigma: 5.7e-7), not
    gate_sigma² itself, which would reject far more often as n grows.
    """
    false_rejection = math.erfc(gate_sigma / math.sqrt(2.0))
    return gate_sigma**2 if dim == 1 else float(chi2.isf(false_rejection, dim))


class _BodyVelocityEkf(ExtendedKalmanFilter):  # type: ignore[misc]  # filterpy ships no type hints
    """filterpy's EKF with the nonlinear state prediction; filterpy propagates P with F (our Jacobian)."""

    x: np.ndarray  # column (7, 1), as filterpy keeps it

    def __init__(self) -> None:
        super().__init__(dim_x=STATE_DIM, dim_z=3)
        self.dt_s = 0.0
        self.accel: tuple[float, float] | None = None  # the body velocity's rate over this step, if known

    def predict_x(self, u: object = 0) -> None:
        x = self.x[:, 0]
        yaw, vx, vy = x[YAW], x[VX], x[VY]
        c, s = math.cos(yaw), math.sin(yaw)
        new = x.copy()
        new[X] += (vx * c - vy * s) * self.dt_s
        new[Y] += (vx * s + vy * c) * self.dt_s
        new[YAW] = wrap_angle_rad(yaw + x[YAW_RATE] * self.dt_s)
        if self.accel is not None:
            new[VX] += self.accel[0] * self.dt_s
            new[VY] += self.accel[1] * self.dt_s
        self.x = new.reshape(STATE_DIM, 1)


class PlanarEkf:
    """Pose, body velocity and gyro bias of one vehicle; predict at the estimation rate, then fuse."""

    def __init__(
        self,
        params: EkfParams,
        x_m: float = 0.0,
        y_m: float = 0.0,
        yaw_rad: float = 0.0,
        *,
        vx_m_s: float = 0.0,
        vy_m_s: float = 0.0,
        yaw_rate_rad_s: float = 0.0,
    ) -> None:
        self.params = params
        self.rejected_odometry = 0
        self.rejected_gyro = 0
        self.rejected_marker = 0
        self.fused_marker = 0
        self.marker_recoveries = 0
        self._marker_rejections_in_a_row = 0
        self._pose_threshold = gate_threshold(params.gate_sigma, 3)
        self._r_pose = np.diag([params.marker_position_std_m**2] * 2 + [params.marker_yaw_std_rad**2])
        self._odometry_threshold = gate_threshold(params.gate_sigma, 3)
        self._gyro_threshold = gate_threshold(params.gate_sigma, 1)
        self._r_odometry = np.diag(
            [params.odometry_velocity_std_m_s**2] * 2 + [params.odometry_yaw_rate_std_rad_s**2]
        )
        self._r_gyro = np.array([[params.gyro_std_rad_s**2]])
        self._r_gyro_var = float(self._r_gyro[0, 0])
        # The fused noise matrices of the usual updates (odometry not slipping), built once rather than
        # on every cycle: keyed by (odometry fused, gyro fused); the same values as built per update.
        odometry_var, gyro_var = np.diag(self._r_odometry), np.diag(self._r_gyro)
        self._r_fused = {(True, True): np.diag(np.concatenate([odometry_var, gyro_var])),
                         (True, False): np.diag(odometry_var), (False, True): np.diag(gyro_var)}
        self._slip_threshold = gate_threshold(params.slip_gate_sigma, 3)
        # Continuous process noise density: only the velocities and the biases are driven.
        bias_walk = [params.gyro_bias_walk_rad_s**2] + [params.accel_bias_walk_m_s2**2] * 2
        self._qc = np.diag(
            [0.0, 0.0, 0.0, params.accel_noise_m_s2**2, params.accel_noise_m_s2**2,
             params.yaw_accel_noise_rad_s2**2, *bias_walk]
        )
        # With the accelerometer as input the velocities are driven by its sample noise instead.
        self._qc_imu = np.diag([0.0, 0.0, 0.0, 0.0, 0.0, params.yaw_accel_noise_rad_s2**2, *bias_walk])
        self._qc_dt_s = math.nan  # the step length of the two products below (NaN: none yet)
        self._qc_dt, self._qc_imu_dt = self._qc * 0.0, self._qc_imu * 0.0
        self.slip_events = 0  # onsets of slip
        self.slip_time_s = 0.0  # time spent slipping, at the estimation rate
        self.slip_resets = 0
        self.rest_resets = 0  # slips ended by the vehicle seen at rest (rest_* parameters)
        self._rest_since_s: float | None = None  # since when the wheels stand and the accelerometer is quiet
        self._slip_since_s: float | None = None  # time since the present slip began (None: not slipping)
        self._slip_seen_s = 0.0  # when the odometry last disagreed
        # The body velocity integrated from the accelerometer alone, and (time, odometry velocity, that
        # integral) at each odometry update over the last slip window: the differential slip test.
        # Pairs of plain floats, not 2-element arrays: the same sums element by element, without numpy's
        # per-call overhead at 100 Hz (issue 4).
        self._inertial_v: tuple[float, float] = (0.0, 0.0)
        self._odometry_history: deque[tuple[float, tuple[float, float], tuple[float, float]]] = deque()
        self._time_s = 0.0
        self._identity = np.eye(STATE_DIM)
        self._kf = _BodyVelocityEkf()
        self._kf.P[GYRO_BIAS, GYRO_BIAS] = params.initial_bias_std_rad_s**2
        self._kf.P[ACCEL_BIAS_X, ACCEL_BIAS_X] = self._kf.P[ACCEL_BIAS_Y, ACCEL_BIAS_Y] = \
            params.initial_accel_bias_std_m_s2**2
        self.reset(x_m, y_m, yaw_rad, vx_m_s=vx_m_s, vy_m_s=vy_m_s, yaw_rate_rad_s=yaw_rate_rad_s)

    def reset(
        self,
        x_m: float,
        y_m: float,
        yaw_rad: float,
        *,
        vx_m_s: float = 0.0,
        vy_m_s: float = 0.0,
        yaw_rate_rad_s: float = 0.0,
    ) -> None:
        """Re-initialise pose and velocity with the initial uncertainty.

        The IMU bias estimates and their covariance are kept: they belong to the sensor, not to the
        pose, and take about a minute of driving to learn.
        """
        p = self.params
        biases = slice(GYRO_BIAS, STATE_DIM)
        bias = self._kf.x[biases, 0].copy()
        bias_cov = self._kf.P[biases, biases].copy()
        x = np.array([x_m, y_m, wrap_angle_rad(yaw_rad), vx_m_s, vy_m_s, yaw_rate_rad_s, *bias])
        self._kf.x = x.reshape(STATE_DIM, 1)
        P = np.zeros((STATE_DIM, STATE_DIM))
        P[:GYRO_BIAS, :GYRO_BIAS] = np.diag(
            [p.initial_position_std_m**2, p.initial_position_std_m**2, p.initial_yaw_std_rad**2,
             p.initial_velocity_std_m_s**2, p.initial_velocity_std_m_s**2, p.initial_yaw_rate_std_rad_s**2]
        )
        P[biases, biases] = bias_cov
        self._kf.P = P
        self._slip_since_s = None
        self._rest_since_s = None

    def predict(self, dt_s: float, accel_body_m_s2: tuple[float, float] | None = None) -> None:
        """Propagate over dt_s; with the accelerometer's body-frame sample (m/s^2), the velocity follows it."""
        if not dt_s > 0.0:
            raise ValueError(f"dt_s must be positive, got {dt_s}")
        kf = self._kf
        x = kf.x[:, 0].tolist()  # plain floats: the same arithmetic as on numpy scalars, faster
        yaw, vx, vy, wz = x[YAW], x[VX], x[VY], x[YAW_RATE]
        c, s = math.cos(yaw), math.sin(yaw)
        # A = d f / d x of the continuous model; the Euler step x + f(x) dt has Jacobian I + A dt.
        A = np.zeros((STATE_DIM, STATE_DIM))
        A[X, YAW], A[X, VX], A[X, VY] = -vx * s - vy * c, c, -s
        A[Y, YAW], A[Y, VX], A[Y, VY] = vx * c - vy * s, s, c
        A[YAW, YAW_RATE] = 1.0
        accel: tuple[float, float] | None = None
        if dt_s != self._qc_dt_s:  # Qc dt, the same product for the same step (every cycle in lockstep)
            self._qc_dt_s, self._qc_dt, self._qc_imu_dt = dt_s, self._qc * dt_s, self._qc_imu * dt_s
        if accel_body_m_s2 is None:
            qc, qc_dt = self._qc, self._qc_dt
        else:
            # The accelerometer reads the body velocity's rate plus the transport term w x v:
            # dvx/dt = ax - bx + w vy, dvy/dt = ay - by - w vx.
            ax, ay = accel_body_m_s2
            accel = (ax - x[ACCEL_BIAS_X] + wz * vy, ay - x[ACCEL_BIAS_Y] - wz * vx)
            A[VX, VY], A[VX, YAW_RATE], A[VX, ACCEL_BIAS_X] = wz, vy, -1.0
            A[VY, VX], A[VY, YAW_RATE], A[VY, ACCEL_BIAS_Y] = -wz, -vx, -1.0
            qc, qc_dt = self._qc_imu, self._qc_imu_dt
        # Discrete Q from the density by the series of exp(A t) Qc exp(A t)^T integrated over dt: the
        # dt² and dt³ terms carry the velocity noise into position and yaw (the constant-velocity Q).
        # Halving is exact, so (M dt²) / 2 = M (dt² / 2): one numpy call fewer, the same bits.
        A_qc = A @ qc  # twice in the series: computed once (the same product, so the same bits)
        A_T = A.T
        Q = qc_dt + (A_qc + qc @ A_T) * (dt_s**2 / 2.0) + A_qc @ A_T * dt_s**3 / 3.0
        if accel is None:
            self._odometry_history.clear()  # the differential test needs the accelerometer throughout
        else:
            inertial = self._inertial_v
            self._inertial_v = (inertial[0] + accel[0] * dt_s, inertial[1] + accel[1] * dt_s)
            # One sample's noise held over the step: a velocity error of accel_input_std dt.
            Q[VX, VX] += (self.params.accel_input_std_m_s2 * dt_s) ** 2
            Q[VY, VY] += (self.params.accel_input_std_m_s2 * dt_s) ** 2
        F = self._identity + A * dt_s
        kf.F = F
        kf.Q = Q
        kf.dt_s = dt_s
        kf.accel = accel
        # The state prediction of `_BodyVelocityEkf.predict_x` on the floats above (the same operations
        # in the same order), then filterpy's P = F P F^T + Q, without the copies of the prior its
        # predict keeps for its own update, which `_update` does not use.
        new = x.copy()
        new[X] = x[X] + (vx * c - vy * s) * dt_s
        new[Y] = x[Y] + (vx * s + vy * c) * dt_s
        new[YAW] = wrap_angle_rad(yaw + wz * dt_s)
        if accel is not None:
            new[VX] = vx + accel[0] * dt_s
            new[VY] = vy + accel[1] * dt_s
        kf.x = np.array(new, dtype=np.float64).reshape(STATE_DIM, 1)
        kf.P = np.dot(F, kf.P).dot(F.T) + Q
        self._time_s += dt_s
        if self._slip_since_s is not None:
            self.slip_time_s += dt_s

    def update_odometry(self, vx_m_s: float, vy_m_s: float, yaw_rate_rad_s: float) -> bool:
        """Fuse the body twist from the wheels, with slip detection when the accelerometer drives the
        prediction. False (and counted) if the gate rejected it."""
        accepted, _ = self.update_odometry_and_gyro((vx_m_s, vy_m_s, yaw_rate_rad_s), None)
        return bool(accepted)

    def update_odometry_and_gyro(self, odometry: tuple[float, float, float] | None,
                                 gyro_rad_s: float | None) -> tuple[bool | None, bool | None]:
        """Fuse the wheels' body twist (slip-checked) and a gyro reading of the same instant in one
        update: each is gated on the prediction alone, the accepted ones are fused together (the same
        estimate as fusing them one after the other, their noises being independent, at half the cost).
        Returns (odometry accepted, gyro accepted), None for a measurement not given."""
        kf = self._kf
        P = kf.P
        # The state as plain floats: the innovations z - H x element by element. H only selects (and adds
        # the yaw rate and the gyro bias, two terms), so each is the same IEEE operation the matrix product
        # did, and the update takes them as they are instead of computing z - H x again.
        x = kf.x[:, 0].tolist()
        innovations: list[float] = []
        rows: list[np.ndarray] = []
        noises: list[np.ndarray] = []
        odometry_ok: bool | None = None
        gyro_ok: bool | None = None
        if odometry is not None:
            # H selects vx, vy and the yaw rate: S is a block of P, the innovation a slice of x.
            odometry_innovation = [odometry[0] - x[VX], odometry[1] - x[VY], odometry[2] - x[YAW_RATE]]
            innovation = np.array(odometry_innovation)
            S = P[VX:YAW_RATE + 1, VX:YAW_RATE + 1] + self._r_odometry
            nis = float(innovation @ _solve(S, innovation))
            if kf.accel is not None and self._at_rest(odometry, kf.accel):
                self._velocity_change_disagrees(odometry[0], odometry[1])  # its window goes on
                if nis > self._slip_threshold or self._slip_since_s is not None:
                    # Seen at rest, the wheels are right: what disagrees is the estimate (EkfParams.rest_*).
                    for i, state in enumerate((VX, VY, YAW_RATE)):  # in place: P is kf.P
                        P[state, state] += odometry_innovation[i] ** 2
                    S = P[VX:YAW_RATE + 1, VX:YAW_RATE + 1] + self._r_odometry
                    nis = float(innovation @ _solve(S, innovation))
                    self.rest_resets += 1
                self._slip_since_s = None
            elif kf.accel is not None:
                self._detect_slip(nis > self._slip_threshold
                                  or self._velocity_change_disagrees(odometry[0], odometry[1]),
                                  odometry_innovation)
            else:
                # Without the accelerometer the wheels are the only measure of the velocity: nothing to
                # check them against but the gate.
                self._slip_since_s = None
                self._rest_since_s = None
            R = self._r_odometry
            if self.slipping:
                R = R * self.params.slip_variance_factor
                nis = float(innovation @ _solve(S - self._r_odometry + R, innovation))
            odometry_ok = nis <= self._odometry_threshold
            if odometry_ok:
                innovations += odometry_innovation
                rows.append(_H_ODOMETRY)
                noises.append(R)
            else:
                self.rejected_odometry += 1
        if gyro_rad_s is not None:
            innovation_g = gyro_rad_s - (x[YAW_RATE] + x[GYRO_BIAS])
            item = P.item
            s_g = item(YAW_RATE, YAW_RATE) + 2.0 * item(YAW_RATE, GYRO_BIAS) + item(GYRO_BIAS, GYRO_BIAS) \
                + self._r_gyro_var
            gyro_ok = bool(innovation_g * innovation_g / s_g <= self._gyro_threshold)
            if gyro_ok:
                innovations.append(innovation_g)
                rows.append(_H_GYRO)
                noises.append(self._r_gyro)
            else:
                self.rejected_gyro += 1
        if rows:
            H = rows[0] if len(rows) == 1 else _H_ODOMETRY_GYRO
            R_fused = self._r_fused[(bool(odometry_ok), bool(gyro_ok))] if not (odometry_ok and self.slipping) \
                else np.diag(np.concatenate([np.diag(n) for n in noises]))
            self._update_innovation(np.array(innovations).reshape(-1, 1), H, R_fused)
        return odometry_ok, gyro_ok

    def _at_rest(self, odometry: tuple[float, float, float], accel: tuple[float, float]) -> bool:
        """The wheels have stood and the accelerometer been quiet for slip_hold_s (the rest_* parameters)."""
        p = self.params
        if not (abs(odometry[0]) <= p.rest_speed_m_s and abs(odometry[1]) <= p.rest_speed_m_s
                and abs(odometry[2]) <= p.rest_yaw_rate_rad_s
                and accel[0] * accel[0] + accel[1] * accel[1] <= p.rest_accel_m_s2 * p.rest_accel_m_s2):
            self._rest_since_s = None
            return False
        if self._rest_since_s is None:
            self._rest_since_s = self._time_s
        return self._time_s - self._rest_since_s >= p.slip_hold_s - 1e-9

    def _velocity_change_disagrees(self, vx_m_s: float, vy_m_s: float) -> bool:
        """The odometry's velocity changed over the slip window by more than the accelerometer says."""
        history = self._odometry_history
        history.append((self._time_s, (vx_m_s, vy_m_s), self._inertial_v))
        while len(history) > 1 and self._time_s - history[1][0] >= self.params.slip_window_s - 1e-9:
            history.popleft()
        t0, odometry0, inertial0 = history[0]
        if self._time_s - t0 < self.params.slip_window_s - 1e-9:
            return False  # not a whole window yet
        odometry, inertial = history[-1][1], self._inertial_v
        residual_x = (odometry[0] - odometry0[0]) - (inertial[0] - inertial0[0])
        residual_y = (odometry[1] - odometry0[1]) - (inertial[1] - inertial0[1])
        return bool(math.hypot(residual_x, residual_y) > self.params.slip_delta_threshold_m_s)

    def _detect_slip(self, disagrees: bool, innovation: list[float]) -> None:
        p = self.params
        if disagrees:
            self._slip_seen_s = self._time_s
            if self._slip_since_s is None:
                self._slip_since_s = self._time_s
                self.slip_events += 1
            elif self._time_s - self._slip_since_s > p.slip_max_s:
                # The wheels cannot slip this long at a stretch: the predicted velocity is what is off.
                for i, state in enumerate((VX, VY, YAW_RATE)):
                    self._kf.P[state, state] += innovation[i] ** 2
                self.slip_resets += 1
                self._slip_since_s = None
            return
        if self._slip_since_s is not None and self._time_s - self._slip_seen_s >= p.slip_hold_s:
            self._slip_since_s = None

    @property
    def slipping(self) -> bool:
        """The wheel odometry disagrees with the IMU now (and its covariance is inflated)."""
        return self._slip_since_s is not None

    def update_gyro(self, yaw_rate_rad_s: float) -> bool:
        """Fuse a gyro reading, modelled as the yaw rate plus the bias. False if gated out."""
        _, accepted = self.update_odometry_and_gyro(None, yaw_rate_rad_s)
        return bool(accepted)

    def update_marker_fix(self, x_m: float, y_m: float, yaw_rad: float) -> bool:
        """Fuse an absolute pose from a floor code. False (and counted) if the gate rejected it."""
        # The yaw measurement is brought within half a turn of the estimate, so the innovation is the
        # shortest angle between them.
        yaw = float(self._kf.x[YAW, 0]) + math.remainder(yaw_rad - float(self._kf.x[YAW, 0]), math.tau)
        z = np.array([[x_m], [y_m], [yaw]])
        accepted = self._fuse(z, _H_POSE, self._r_pose, self._pose_threshold)
        if accepted:
            self.fused_marker += 1
            self._marker_rejections_in_a_row = 0
            return True
        self.rejected_marker += 1
        self._marker_rejections_in_a_row += 1
        if self._marker_rejections_in_a_row < MARKER_RECOVERY_AFTER:
            return False
        # Codes that passed the map check keep disagreeing with an estimate that is sure of itself:
        # the estimate has drifted (wheels slipped unnoticed), not the floor. Widen the pose
        # uncertainty to the disagreement and take the fix, rather than gate out every code for good.
        innovation = z - _H_POSE @ self._kf.x
        for i, state in enumerate((X, Y, YAW)):
            self._kf.P[state, state] += float(innovation[i, 0]) ** 2
        self.marker_recoveries += 1
        self._marker_rejections_in_a_row = 0
        return self._fuse(z, _H_POSE, self._r_pose, self._pose_threshold)

    def _passes_gate(self, z: np.ndarray, H: np.ndarray, R: np.ndarray, threshold: float) -> bool:
        # Angles come in unwrapped near the estimate (update_marker_fix): the innovation is plain.
        innovation = z - H @ self._kf.x
        S = H @ self._kf.P @ H.T + R
        return bool((innovation.T @ _solve(S, innovation)).item() <= threshold)

    def _fuse(self, z: np.ndarray, H: np.ndarray, R: np.ndarray, threshold: float) -> bool:
        if not self._passes_gate(z, H, R, threshold):
            return False
        self._update(z, H, R)
        return True

    def _update(self, z: np.ndarray, H: np.ndarray, R: np.ndarray) -> None:
        """The Kalman update of filterpy's state (x, P) in Joseph form. Done here rather than by
        ExtendedKalmanFilter.update, which recomputes S and its inverse and copies the state three
        times: 60 us of the 100 Hz estimation group, on each of its updates."""
        self._update_innovation(z - H @ self._kf.x, H, R)

    def _update_innovation(self, innovation: np.ndarray, H: np.ndarray, R: np.ndarray) -> None:
        """`_update` given the innovation z - H x (a column)."""
        kf = self._kf
        P = kf.P
        PHt = P @ H.T
        S = H @ PHt + R
        K = _solve(S, PHt.T).T  # S is symmetric: K = P H^T S^-1
        x = kf.x + K @ innovation
        I_KH = self._identity - K @ H
        kf.P = I_KH @ P @ I_KH.T + K @ R @ K.T
        # The yaw wrapped and np.clip on the two biases, as plain floats (min/max keep a NaN as np.clip does).
        limit = self.params.accel_bias_limit_m_s2
        x[YAW, 0] = wrap_angle_rad(float(x[YAW, 0]))
        x[ACCEL_BIAS_X, 0] = min(max(float(x[ACCEL_BIAS_X, 0]), -limit), limit)
        x[ACCEL_BIAS_Y, 0] = min(max(float(x[ACCEL_BIAS_Y, 0]), -limit), limit)
        kf.x = x

    @property
    def x_m(self) -> float:
        return float(self._kf.x[X, 0])

    @property
    def y_m(self) -> float:
        return float(self._kf.x[Y, 0])

    @property
    def yaw_rad(self) -> float:
        return wrap_angle_rad(float(self._kf.x[YAW, 0]))

    @property
    def velocity_body(self) -> tuple[float, float, float]:
        """(vx_m_s, vy_m_s, yaw_rate_rad_s) in the body frame."""
        x = self._kf.x[:, 0]
        return float(x[VX]), float(x[VY]), float(x[YAW_RATE])

    @property
    def gyro_bias_rad_s(self) -> float:
        return float(self._kf.x[GYRO_BIAS, 0])

    @property
    def state(self) -> np.ndarray:
        """Copy of the state vector (7,), in the order of the module docstring; yaw already wrapped."""
        return np.array(self._kf.x[:, 0], dtype=np.float64, copy=True)

    @property
    def covariance(self) -> np.ndarray:
        return np.array(self._kf.P, dtype=np.float64, copy=True)

    @property
    def position_std_m(self) -> float:
        """Standard deviation along the worst horizontal direction."""
        # The larger eigenvalue of the symmetric 2 x 2 block, in closed form (eigvalsh cost 10x more, at
        # every wheel-loop cycle).
        P = self._kf.P
        a, d, b = float(P[X, X]), float(P[Y, Y]), 0.5 * float(P[X, Y] + P[Y, X])
        largest = 0.5 * (a + d) + math.hypot(0.5 * (a - d), b)
        return math.sqrt(max(largest, 0.0))
