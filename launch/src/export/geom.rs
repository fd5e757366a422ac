//! Rigid transforms in f64 with quaternions as nuScenes writes them
//! (`w, x, y, z`).

use mineloop_protocol::foxglove as fg;

/// A rigid transform: rotate by `q`, then translate by `t`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pose {
    /// Translation.
    pub t: [f64; 3],
    /// Unit quaternion `w, x, y, z`.
    pub q: [f64; 4],
}

/// `a * b` (apply `b`, then `a`).
pub fn qmul(a: [f64; 4], b: [f64; 4]) -> [f64; 4] {
    let [aw, ax, ay, az] = a;
    let [bw, bx, by, bz] = b;
    [
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ]
}

/// The rotation of `v` by the unit quaternion `q`.
pub fn rotate(q: [f64; 4], v: [f64; 3]) -> [f64; 3] {
    let [w, x, y, z] = q;
    // v + 2 w (u x v) + 2 u x (u x v), u = (x, y, z).
    let u = [x, y, z];
    let c = cross(u, v);
    let cc = cross(u, c);
    [
        v[0] + 2.0 * (w * c[0] + cc[0]),
        v[1] + 2.0 * (w * c[1] + cc[1]),
        v[2] + 2.0 * (w * c[2] + cc[2]),
    ]
}

fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

/// The conjugate (the inverse of a unit quaternion).
pub fn conj(q: [f64; 4]) -> [f64; 4] {
    [q[0], -q[1], -q[2], -q[3]]
}

/// The quaternion of a rotation by `yaw` about z.
pub fn q_yaw(yaw: f64) -> [f64; 4] {
    [(yaw / 2.0).cos(), 0.0, 0.0, (yaw / 2.0).sin()]
}

/// The yaw of a quaternion (heading of its x axis in the xy plane), by
/// the protocol's one formula.
pub fn yaw_of(q: [f64; 4]) -> f64 {
    mineloop_protocol::yaw_of(&fg::Quaternion {
        w: q[0],
        x: q[1],
        y: q[2],
        z: q[3],
    })
}

impl Pose {
    /// The pose of a message's translation and rotation (`None` if either
    /// is missing): `foxglove.Pose`, `FrameTransform`, an agent's pose.
    pub fn from_parts(t: Option<fg::Vector3>, q: Option<fg::Quaternion>) -> Option<Pose> {
        let (t, q) = (t?, q?);
        Some(Pose {
            t: [t.x, t.y, t.z],
            q: [q.w, q.x, q.y, q.z],
        })
    }

    /// `self * p` for a point.
    pub fn apply(&self, p: [f64; 3]) -> [f64; 3] {
        let r = rotate(self.q, p);
        [r[0] + self.t[0], r[1] + self.t[1], r[2] + self.t[2]]
    }

    /// `self * other`.
    pub fn compose(&self, other: &Pose) -> Pose {
        Pose {
            t: self.apply(other.t),
            q: qmul(self.q, other.q),
        }
    }

    /// The inverse transform.
    pub fn inverse(&self) -> Pose {
        let qi = conj(self.q);
        let t = rotate(qi, self.t);
        Pose {
            t: [-t[0], -t[1], -t[2]],
            q: qi,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rotations_compose_and_invert() {
        let a = Pose {
            t: [1.0, 2.0, 3.0],
            q: qmul(
                q_yaw(0.4),
                [0.9950041652780258, 0.09983341664682815, 0.0, 0.0],
            ),
        };
        let b = Pose {
            t: [-4.0, 0.5, 1.0],
            q: q_yaw(-1.1),
        };
        let p = [0.3, -7.0, 2.0];
        let ab = a.compose(&b).apply(p);
        let a_b = a.apply(b.apply(p));
        let back = a.inverse().apply(a.apply(p));
        for k in 0..3 {
            assert!((ab[k] - a_b[k]).abs() < 1e-12);
            assert!((back[k] - p[k]).abs() < 1e-12);
        }
        // A quarter turn about z takes x to y.
        let r = rotate(q_yaw(std::f64::consts::FRAC_PI_2), [1.0, 0.0, 0.0]);
        assert!(r[0].abs() < 1e-12 && (r[1] - 1.0).abs() < 1e-12);
        assert!((yaw_of(q_yaw(2.5)) - 2.5).abs() < 1e-12);
    }
}
