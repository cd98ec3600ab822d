//! The constant-velocity Kalman filter on the 10-dimensional box state and
//! its heading handling (the module documentation of [`super`] gives the
//! model and the AB3DMOT noise settings).

use crate::pipeline::geometry::Box3d;
use nalgebra::{SMatrix, SVector};
use std::f64::consts::{FRAC_PI_2, PI, TAU};

pub(super) type State = SVector<f64, 10>;
pub(super) type StateCov = SMatrix<f64, 10, 10>;
pub(super) type Measurement = SVector<f64, 7>;
pub(super) type Observation = SMatrix<f64, 7, 10>;

/// Initial state variances: 10 for the observed box, 10 * 1000 for the
/// velocities (AB3DMOT release).
const P0_DIAG: [f64; 10] = [
    10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10_000.0, 10_000.0, 10_000.0,
];
/// Process noise variances: 1 for the box, 0.01 for the velocities.
const Q_DIAG: [f64; 10] = [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.01, 0.01, 0.01];
/// Measurement noise variance (R = I).
const R_VAR: f64 = 1.0;

/// Wrap an angle to `[-pi, pi)`.
pub(super) fn wrap_angle(a: f64) -> f64 {
    a - TAU * ((a + PI) / TAU).floor()
}

/// The predicted heading to use against a detection heading `det` (already
/// wrapped): flipped by pi when the two differ by more than 90 degrees, and
/// moved by a multiple of 2 pi so that it lies within 90 degrees of `det`.
pub(super) fn align_heading(pred: f64, det: f64) -> f64 {
    let mut d = wrap_angle(det - pred);
    if d > FRAC_PI_2 {
        d -= PI;
    } else if d < -FRAC_PI_2 {
        d += PI;
    }
    det - d
}

pub(super) fn measurement(b: &Box3d) -> Measurement {
    Measurement::from([b.x, b.y, b.z, wrap_angle(b.ry), b.l, b.w, b.h])
}

/// Constant-velocity Kalman filter on the 10-dimensional box state.
#[derive(Clone, Debug)]
pub(super) struct Filter {
    pub(super) x: State,
    pub(super) p: StateCov,
}

impl Filter {
    pub(super) fn new(z: &Measurement) -> Self {
        let mut x = State::zeros();
        x.fixed_rows_mut::<7>(0).copy_from(z);
        Filter {
            x,
            p: StateCov::from_diagonal(&State::from(P0_DIAG)),
        }
    }

    fn transition() -> StateCov {
        let mut f = StateCov::identity();
        for k in 0..3 {
            f[(k, k + 7)] = 1.0;
        }
        f
    }

    fn observation() -> Observation {
        Observation::identity()
    }

    pub(super) fn predict(&mut self) {
        let f = Self::transition();
        self.x = f * self.x;
        self.x[3] = wrap_angle(self.x[3]);
        self.p = f * self.p * f.transpose() + StateCov::from_diagonal(&State::from(Q_DIAG));
    }

    /// Update with a measurement whose heading is wrapped; the heading
    /// correction is applied first. `None` when the innovation covariance
    /// cannot be inverted.
    pub(super) fn update(&mut self, z: &Measurement) -> Option<()> {
        self.x[3] = align_heading(self.x[3], z[3]);
        let h = Self::observation();
        let r = SMatrix::<f64, 7, 7>::identity() * R_VAR;
        let s = h * self.p * h.transpose() + r;
        let k = self.p * h.transpose() * s.try_inverse()?;
        self.x += k * (z - h * self.x);
        self.x[3] = wrap_angle(self.x[3]);
        let i_kh = StateCov::identity() - k * h;
        self.p = i_kh * self.p * i_kh.transpose() + k * r * k.transpose();
        Some(())
    }

    pub(super) fn box3d(&self) -> Box3d {
        let x = &self.x;
        Box3d {
            x: x[0],
            y: x[1],
            z: x[2],
            ry: x[3],
            l: x[4],
            w: x[5],
            h: x[6],
        }
    }
}
