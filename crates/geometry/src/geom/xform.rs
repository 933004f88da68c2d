//! 4x4 rigid transforms (column vectors: p_world = M * p_local), the model matrix of a
//! geom (XForm, pivot, attachment) and planar symmetry (vsp3-subset.md §2).

use crate::mesh::Vec3;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Mat4(pub [[f64; 4]; 4]);

impl Mat4 {
    pub fn identity() -> Mat4 {
        let mut m = [[0.0; 4]; 4];
        for (i, row) in m.iter_mut().enumerate() {
            row[i] = 1.0;
        }
        Mat4(m)
    }
    pub fn translate(v: Vec3) -> Mat4 {
        let mut m = Mat4::identity();
        m.0[0][3] = v[0];
        m.0[1][3] = v[1];
        m.0[2][3] = v[2];
        m
    }
    pub fn scale(v: Vec3) -> Mat4 {
        let mut m = Mat4::identity();
        m.0[0][0] = v[0];
        m.0[1][1] = v[1];
        m.0[2][2] = v[2];
        m
    }
    fn rot(axis: usize, deg: f64) -> Mat4 {
        let (s, c) = deg.to_radians().sin_cos();
        let mut m = Mat4::identity();
        let (i, j) = match axis {
            0 => (1, 2),
            1 => (2, 0),
            _ => (0, 1),
        };
        m.0[i][i] = c;
        m.0[i][j] = -s;
        m.0[j][i] = s;
        m.0[j][j] = c;
        m
    }
    pub fn rx(deg: f64) -> Mat4 {
        Mat4::rot(0, deg)
    }
    pub fn ry(deg: f64) -> Mat4 {
        Mat4::rot(1, deg)
    }
    pub fn rz(deg: f64) -> Mat4 {
        Mat4::rot(2, deg)
    }
    pub fn mul(&self, o: &Mat4) -> Mat4 {
        let mut m = [[0.0; 4]; 4];
        for (i, row) in m.iter_mut().enumerate() {
            for (j, cell) in row.iter_mut().enumerate() {
                *cell = (0..4).map(|k| self.0[i][k] * o.0[k][j]).sum();
            }
        }
        Mat4(m)
    }
    pub fn apply(&self, p: Vec3) -> Vec3 {
        let m = &self.0;
        [
            m[0][0] * p[0] + m[0][1] * p[1] + m[0][2] * p[2] + m[0][3],
            m[1][0] * p[0] + m[1][1] * p[1] + m[1][2] * p[2] + m[1][3],
            m[2][0] * p[0] + m[2][1] * p[1] + m[2][2] * p[2] + m[2][3],
        ]
    }
    /// Applies only the linear part (directions).
    pub fn apply_dir(&self, p: Vec3) -> Vec3 {
        let m = &self.0;
        [
            m[0][0] * p[0] + m[0][1] * p[1] + m[0][2] * p[2],
            m[1][0] * p[0] + m[1][1] * p[1] + m[1][2] * p[2],
            m[2][0] * p[0] + m[2][1] * p[1] + m[2][2] * p[2],
        ]
    }
    pub fn translation(&self) -> Vec3 {
        [self.0[0][3], self.0[1][3], self.0[2][3]]
    }
    pub fn rotation_only(&self) -> Mat4 {
        let mut m = *self;
        m.0[0][3] = 0.0;
        m.0[1][3] = 0.0;
        m.0[2][3] = 0.0;
        m
    }
    /// Inverse of a rigid transform (rotation + translation).
    pub fn rigid_inverse(&self) -> Mat4 {
        let mut r = Mat4::identity();
        for i in 0..3 {
            for j in 0..3 {
                r.0[i][j] = self.0[j][i];
            }
        }
        let t = self.translation();
        let rt = r.apply_dir(t);
        r.0[0][3] = -rt[0];
        r.0[1][3] = -rt[1];
        r.0[2][3] = -rt[2];
        r
    }
    pub fn determinant3(&self) -> f64 {
        let m = &self.0;
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1]) - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    }
}

/// `T(C) * Rx * Ry * Rz * T(-C)`: rotations about the pivot `c`, Z applied first.
pub fn rotate_about(c: Vec3, rx: f64, ry: f64, rz: f64) -> Mat4 {
    Mat4::translate(c)
        .mul(&Mat4::rx(rx))
        .mul(&Mat4::ry(ry))
        .mul(&Mat4::rz(rz))
        .mul(&Mat4::translate([-c[0], -c[1], -c[2]]))
}

/// The symmetric copies of `m` for planar-symmetry bitmask `flag` (1 = XY, 2 = XZ, 4 = YZ)
/// in frame `s`: the original first, each set bit doubling the list.
pub fn symmetry_copies(m: Mat4, flag: i32, s: Mat4) -> Vec<Mat4> {
    let mut out = vec![m];
    let s_inv = s.rigid_inverse();
    for (bit, refl) in [(1, [1.0, 1.0, -1.0]), (2, [1.0, -1.0, 1.0]), (4, [-1.0, 1.0, 1.0])] {
        if flag & bit != 0 {
            let r = s.mul(&Mat4::scale(refl)).mul(&s_inv);
            let copies: Vec<Mat4> = out.iter().map(|w| r.mul(w)).collect();
            out.extend(copies);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rotations_and_inverse() {
        let m = Mat4::translate([1.0, 2.0, 3.0]).mul(&Mat4::rz(90.0));
        let p = m.apply([1.0, 0.0, 0.0]);
        assert!((p[0] - 1.0).abs() < 1e-12 && (p[1] - 3.0).abs() < 1e-12);
        let back = m.rigid_inverse().apply(p);
        assert!((back[0] - 1.0).abs() < 1e-12 && back[1].abs() < 1e-12);
        let copies = symmetry_copies(Mat4::identity(), 2 | 4, Mat4::identity());
        assert_eq!(copies.len(), 4);
        assert!(copies[1].determinant3() < 0.0 && copies[3].determinant3() > 0.0);
    }
}
