//! Property tests (issue 10, item 4): the SDF grid's analytic gradient against finite
//! differences on random analytic fields, and the OBJ writer/reader round trip.

use proptest::prelude::*;
use umbra::mesh::Mesh;
use umbra::recon::grid::SdfGrid;

proptest! {
    #![proptest_config(ProptestConfig { cases: 48, .. ProptestConfig::default() })]

    /// Inside one cell the trilinear interpolant is linear along each axis, so a central
    /// difference along an axis is exact up to f32 round-off: the gradient must match it.
    #[test]
    fn sdf_gradient_matches_finite_differences(
        c in (0.3..0.7f64, 0.3..0.7f64, 0.3..0.7f64),
        radius in 0.1..0.35f64,
        wave in (0.0..0.05f64, 1.0..12.0f64),
        voxel in 0.02..0.06f64,
        q in (0.05..0.95f64, 0.05..0.95f64, 0.05..0.95f64),
    ) {
        let n = (1.0 / voxel).ceil() as usize + 1;
        let f = move |p: [f64; 3]| {
            let d = ((p[0] - c.0).powi(2) + (p[1] - c.1).powi(2) + (p[2] - c.2).powi(2)).sqrt() - radius;
            (d + wave.0 * (wave.1 * p[0]).sin() * (wave.1 * p[1]).cos()) as f32
        };
        let g = SdfGrid::from_fn([0.0; 3], voxel, [n; 3], 4.0 * voxel as f32, "board", f);
        let p = [q.0, q.1, q.2];
        let (v, grad) = g.eval_grad(p);
        prop_assert!(v.is_finite() && grad.iter().all(|x| x.is_finite()));
        prop_assert!((v - g.eval(p)).abs() < 1e-6);
        let h = 0.01 * voxel;
        for a in 0..3 {
            // Stay inside the cell: the interpolant's gradient jumps across cell faces.
            let frac = (p[a] / voxel).fract();
            if !(0.02..0.98).contains(&frac) {
                continue;
            }
            let (mut lo, mut hi) = (p, p);
            lo[a] -= h;
            hi[a] += h;
            let fd = (g.eval(hi) - g.eval(lo)) as f64 / (2.0 * h);
            // f32 values up to 4 voxels, spacing 2h = voxel/50: round-off ~ 2 * 4 * 6e-8 * 50 / 2.
            prop_assert!((fd - grad[a] as f64).abs() < 1e-3 * (1.0 + fd.abs()), "axis {a}: fd {fd} grad {}", grad[a]);
        }
    }

    #[test]
    fn obj_round_trip(
        pos in proptest::collection::vec((-1e3..1e3f64, -1e3..1e3f64, -1e3..1e3f64), 3..40),
        tri_seed in proptest::collection::vec((0usize..1000, 0usize..1000, 0usize..1000), 1..60),
        with_normals in any::<bool>(),
    ) {
        let n = pos.len();
        let positions: Vec<[f64; 3]> = pos.iter().map(|&(x, y, z)| [x, y, z]).collect();
        let normals: Vec<[f64; 3]> = if with_normals {
            pos.iter().map(|&(x, y, z)| {
                let l = (x * x + y * y + z * z).sqrt().max(1e-9);
                [x / l, y / l, z / l]
            }).collect()
        } else {
            Vec::new()
        };
        let triangles: Vec<[u32; 3]> = tri_seed.iter().map(|&(a, b, c)| [(a % n) as u32, (b % n) as u32, (c % n) as u32]).collect();
        let m = Mesh { positions, normals, triangles };
        let back = Mesh::parse_obj(&m.to_obj());
        prop_assert!(back.is_ok());
        let back = back.unwrap();
        prop_assert_eq!(&back.triangles, &m.triangles);
        prop_assert_eq!(back.positions.len(), m.positions.len());
        prop_assert_eq!(back.normals.len(), m.normals.len());
        // The writer prints 7 decimals (positions) and 6 (normals): half a unit of the last digit.
        for (a, b) in back.positions.iter().zip(&m.positions) {
            for k in 0..3 {
                prop_assert!((a[k] - b[k]).abs() <= 5.1e-8 + 1e-15 * b[k].abs());
            }
        }
        for (a, b) in back.normals.iter().zip(&m.normals) {
            for k in 0..3 {
                prop_assert!((a[k] - b[k]).abs() <= 5.1e-7);
            }
        }
        // Writing what was read gives the same text (the printed form is a fixed point).
        prop_assert_eq!(back.to_obj(), Mesh::parse_obj(&back.to_obj()).unwrap().to_obj());
    }
}
