//! Property tests for the geometry kernels of `geom` (issue 10, item 4): pose composition and
//! inversion, the rotation/translation round trip, the lens distortion round trip over its
//! valid region, ray-plane and ray-sphere intersections, and natural sort as a total order.
//!
//! Case counts are kept small (64-256) so the whole file runs in about a second in release.

use nalgebra::{Point3, Translation3, UnitQuaternion, Vector2, Vector3};
use proptest::prelude::*;
use umbra::geom::{natural_cmp, pose_from_rt, pose_to_rt, ray_plane, ray_sphere, CameraModel, Pose, Ray};

fn vec3(r: f64) -> impl Strategy<Value = Vector3<f64>> {
    (-r..r, -r..r, -r..r).prop_map(|(x, y, z)| Vector3::new(x, y, z))
}

fn unit3() -> impl Strategy<Value = Vector3<f64>> {
    vec3(1.0).prop_filter("non-degenerate direction", |v| v.norm() > 0.1).prop_map(|v| v.normalize())
}

fn pose() -> impl Strategy<Value = Pose> {
    (vec3(std::f64::consts::PI), vec3(10.0))
        .prop_map(|(w, t)| Pose::from_parts(Translation3::from(t), UnitQuaternion::from_scaled_axis(w)))
}

/// Radial map r -> r (1 + k1 r^2 + k2 r^4 + k3 r^6) is monotonic while its derivative
/// `1 + 3 k1 r^2 + 5 k2 r^4 + 7 k3 r^6` stays positive. The valid region used here is the disc
/// of 0.8 times the first radius where that derivative falls to 0.2 (sampled), capped at 1.2
/// (about 100 degrees field of view); Newton's method converges from `pd` inside it.
fn valid_radius(d: &[f64; 5]) -> f64 {
    let mut r: f64 = 0.0;
    while r < 1.2 {
        let r2 = r * r;
        if 1.0 + 3.0 * d[0] * r2 + 5.0 * d[1] * r2 * r2 + 7.0 * d[4] * r2 * r2 * r2 < 0.2 {
            break;
        }
        r += 1e-3;
    }
    0.8 * r
}

fn camera() -> impl Strategy<Value = CameraModel> {
    (
        200.0..2000.0f64,
        0.9..1.1f64,
        (-0.5..0.3f64, -0.2..0.2f64, -0.003..0.003f64, -0.003..0.003f64, -0.05..0.05f64),
    )
        .prop_map(|(fx, aspect, (k1, k2, p1, p2, k3))| CameraModel {
            width: 1280,
            height: 960,
            fx,
            fy: fx * aspect,
            cx: 640.3,
            cy: 479.6,
            dist: [k1, k2, p1, p2, k3],
        })
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, .. ProptestConfig::default() })]

    #[test]
    fn pose_composition_is_associative_and_inverts(a in pose(), b in pose(), p in vec3(5.0)) {
        let x = Point3::from(p);
        let ab_x = (a * b) * x;
        let a_bx = a * (b * x);
        // Round-off of two 4x4 products on |t| <= 17 m: measured below 1e-13 m.
        prop_assert!((ab_x - a_bx).norm() < 1e-10);
        let back = a.inverse() * (a * x);
        prop_assert!((back - x).norm() < 1e-10);
        let ident = a * a.inverse();
        prop_assert!(ident.translation.vector.norm() < 1e-10 && ident.rotation.angle() < 1e-10);
        // (a b)^-1 = b^-1 a^-1.
        let lhs = (a * b).inverse() * x;
        let rhs = b.inverse() * (a.inverse() * x);
        prop_assert!((lhs - rhs).norm() < 1e-10);
    }

    #[test]
    fn pose_rt_round_trip_and_orthonormalisation(a in pose(), noise in vec3(1e-3), p in vec3(5.0)) {
        let (r, t) = pose_to_rt(&a);
        let b = pose_from_rt(&r, &t);
        let x = Point3::from(p);
        prop_assert!((a * x - b * x).norm() < 1e-10);
        // A rotation matrix carrying text round-off (1e-3 here) is projected back onto SO(3).
        let mut rn = r;
        for (i, row) in rn.iter_mut().enumerate() {
            row[i] += noise[i];
            row[(i + 1) % 3] -= noise[(i + 2) % 3];
        }
        let c = pose_from_rt(&rn, &t);
        let m = c.rotation.to_rotation_matrix().into_inner();
        prop_assert!((m.transpose() * m - nalgebra::Matrix3::identity()).norm() < 1e-9);
        prop_assert!((m.determinant() - 1.0).abs() < 1e-9);
        // The nearest rotation stays within the perturbation of the original.
        prop_assert!(c.rotation.angle_to(&a.rotation) < 1e-2);
    }

    #[test]
    fn distortion_round_trip_over_valid_region(cam in camera(), rho in 0.0..1.0f64, phi in 0.0..std::f64::consts::TAU) {
        let rmax = valid_radius(&cam.dist);
        let p = Vector2::new(phi.cos(), phi.sin()) * (rho * rmax);
        let pd = cam.distort_normalized(p);
        let back = cam.undistort_normalized(pd);
        prop_assert!(back.is_some(), "undistort failed at {:?} (rmax {rmax}) for {:?}", p, cam.dist);
        // Newton stops at 1e-12 normalised; the inverse Jacobian norm in the region is below 5.
        prop_assert!((back.unwrap() - p).norm() < 1e-9);
        // Pixel level: project a 3D point on that ray, unproject the pixel, project again.
        let depth = 0.5 + rho;
        let x = Point3::new(p.x * depth, p.y * depth, depth);
        let px = cam.project(&x).unwrap();
        let ray = cam.pixel_ray(px.x, px.y);
        prop_assert!(ray.is_some());
        let ray = ray.unwrap();
        prop_assert!((ray.norm() - 1.0).abs() < 1e-12);
        prop_assert!((ray - x.coords.normalize()).norm() < 1e-9);
        let px2 = cam.project(&Point3::from(ray * 3.0)).unwrap();
        // 1e-9 normalised times fx <= 2000 px.
        prop_assert!((px2 - px).norm() < 1e-5);
    }

    #[test]
    fn project_rejects_points_behind(cam in camera(), p in vec3(3.0)) {
        let x = Point3::new(p.x, p.y, -p.z.abs());
        prop_assert!(cam.project(&x).is_none());
    }

    #[test]
    fn ray_plane_hits_the_plane(o in vec3(10.0), dir in unit3(), n in unit3(), d in -5.0..5.0f64) {
        let ray = Ray { origin: o, dir };
        match ray_plane(&ray, &n, d) {
            Some(t) => {
                let x = o + dir * t;
                let cos = n.dot(&dir).abs();
                // Round-off of the solve grows as 1/cos; |o|, |d| <= 18 m.
                prop_assert!((n.dot(&x) + d).abs() < 1e-12 * (1.0 + t.abs()) / cos.max(1e-3) + 1e-10,
                    "t {t} cos {cos}");
            }
            None => prop_assert!(n.dot(&dir).abs() < 1e-15),
        }
        // A ray lying in a parallel direction never hits.
        let par = (dir - n * n.dot(&dir)).normalize();
        if par.norm() > 0.5 && (n.dot(&par)).abs() < 1e-16 {
            let hit = ray_plane(&Ray { origin: o, dir: par }, &n, d);
            prop_assert!(hit.is_none());
        }
    }

    #[test]
    fn ray_sphere_entry_exit(o in vec3(5.0), dir in unit3(), c in vec3(2.0), r in 0.01..3.0f64) {
        let ray = Ray { origin: o, dir };
        let oc = o - c;
        let miss_dist = (oc - dir * oc.dot(&dir)).norm();
        match ray_sphere(&ray, &c, r) {
            Some((t0, t1)) => {
                prop_assert!(t0 <= t1);
                for t in [t0, t1] {
                    let x = o + dir * t;
                    // Cancellation in b^2 - c near tangency; measured below 1e-8 m.
                    prop_assert!(((x - c).norm() - r).abs() < 1e-7, "t {t}");
                }
                prop_assert!(miss_dist <= r + 1e-9);
            }
            None => prop_assert!(miss_dist >= r - 1e-9),
        }
    }

    #[test]
    fn natural_cmp_is_a_total_order(a in "[a0-9._]{0,7}", b in "[a0-9._]{0,7}", c in "[a0-9._]{0,7}") {
        use std::cmp::Ordering::*;
        prop_assert_eq!(natural_cmp(&a, &a), Equal);
        prop_assert_eq!(natural_cmp(&a, &b), natural_cmp(&b, &a).reverse());
        prop_assert_eq!(natural_cmp(&a, &b) == Equal, a == b);
        let (ab, bc, ac) = (natural_cmp(&a, &b), natural_cmp(&b, &c), natural_cmp(&a, &c));
        if ab != Greater && bc != Greater {
            prop_assert!(ac != Greater, "{a:?} <= {b:?} <= {c:?} but {a:?} > {c:?}");
        }
    }

    #[test]
    fn natural_cmp_follows_numbers(n in 0u64..1_000_000, m in 0u64..1_000_000, pad in 0usize..3, stem in "[a-z]{0,3}") {
        let a = format!("{stem}{:0w$}.png", n, w = pad + 1);
        let b = format!("{stem}{m}.png");
        if n != m {
            prop_assert_eq!(natural_cmp(&a, &b), n.cmp(&m));
        }
        let mut v: Vec<String> = (0..12u64).map(|i| format!("{stem}{}.png", (i * 7919 + n) % 1000)).collect();
        v.sort_by(|x, y| natural_cmp(x, y));
        let nums: Vec<u64> = v.iter().map(|s| s[stem.len()..s.len() - 4].parse().unwrap()).collect();
        prop_assert!(nums.windows(2).all(|w| w[0] <= w[1]));
    }
}
