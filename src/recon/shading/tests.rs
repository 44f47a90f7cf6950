//! Finite-difference and exactness tests of the shading fit ([`super::pixel_fit`]).

use super::*;

/// A sphere-like field (an ellipsoid's approximate distance, so the trilinear normal varies
/// within a cell) on a small grid, with a few point lights.
fn setup() -> (SdfGrid, Vec<Light>) {
    let g = SdfGrid::from_fn([-1.0, -1.0, -1.0], 0.125, [24, 24, 24], 4.0, "board", |p| {
        let q = [p[0] / 0.6, p[1] / 0.5, p[2] / 0.55];
        ((q[0] * q[0] + q[1] * q[1] + q[2] * q[2]).sqrt() - 1.0) as f32 * 0.55
    });
    let lights = vec![
        Light::Point { position: [0.5, 0.3, 2.5] },
        Light::Point { position: [-1.5, 0.8, 2.0] },
        Light::Point { position: [0.9, -1.6, 1.8] },
        Light::Directional { direction: [0.2, 0.3, 0.93] },
        Light::Point { position: [-0.4, -0.9, 2.6] },
    ];
    (g, lights)
}

/// A linear field: a constant normal, so the dropped second-derivative term is exactly zero.
fn plane() -> SdfGrid {
    SdfGrid::from_fn([-1.0, -1.0, -1.0], 0.125, [24, 24, 24], 4.0, "board", |p| {
        (0.3 * p[0] - 0.2 * p[1] + 0.93 * p[2] - 0.1) as f32
    })
}

/// The lights' relative intensities `E_j`.
const SCALE: [f32; 5] = [1.0, 0.8, 1.2, 0.5, 1.0];

fn obs() -> Vec<(f32, f32)> {
    vec![(0.31, 1.0), (0.22, 1.0), (0.18, 0.7), (0.52, 1.0), (0.27, 1.0)]
}

fn fit(normal: NormalKind) -> FitSettings {
    FitSettings { normal, robust: 0.3, min_intensity: 0.0 }
}

/// A point near the ellipsoid's top, off the grid's lattice.
const X: [f64; 3] = [0.071, -0.043, 0.532];

/// Four photos of the five lights, light 1 in two of them (its parts add up).
fn groups() -> Vec<Vec<usize>> {
    vec![vec![0, 1], vec![2], vec![3, 4], vec![1, 2]]
}

fn grouped_obs() -> Vec<(f32, f32)> {
    vec![(0.55, 1.0), (0.2, 0.8), (0.7, 1.0), (0.4, 1.0)]
}

/// What one fit of the intensities `obs` gives: (loss, dL/dx, dL/dθ).
struct Fitted {
    loss: f32,
    dl_dx: [f32; 3],
    grad: Vec<f32>,
}

/// [`pixel_fit`] at `x` with the light scales [`SCALE`], its own buffers and weight 1; the
/// pixel must carry shading.
fn run(
    g: &SdfGrid,
    lights: &[Light],
    x: [f64; 3],
    f: &FitSettings,
    op: Option<&Opacity>,
    groups: Option<&[Vec<usize>]>,
    obs: &[(f32, f32)],
) -> Fitted {
    let mut bufs = vec![Vec::new(); lights.len()];
    let mut grad = vec![0.0f32; g.values.len()];
    let (loss, dl_dx) = pixel_fit(g, x, None, lights, &SCALE, groups, obs, f, op, &mut bufs, 1.0, &mut grad)
        .expect("the pixel carries shading");
    Fitted { loss, dl_dx, grad }
}

/// dL/dθ at fixed x, against central differences of the loss in each touched value.
/// The robust weights are constants of the step, so the finite difference is taken with
/// the reweighting off.
fn check_grid_gradient(
    normal: NormalKind,
    op: Option<Opacity>,
    groups: Option<&[Vec<usize>]>,
    obs: &[(f32, f32)],
) {
    let (g, lights) = setup();
    let f = FitSettings { robust: 0.0, ..fit(normal) };
    let grad = run(&g, &lights, X, &f, op.as_ref(), groups, obs).grad;
    let touched: Vec<usize> = (0..grad.len()).filter(|&i| grad[i] != 0.0).collect();
    assert!(touched.len() >= 8, "only {} values touched", touched.len());
    let scale = touched.iter().map(|&i| grad[i].abs()).fold(0.0, f32::max);
    for &i in &touched {
        let h = 1e-3f32;
        let mut gp = g.clone();
        gp.values[i] += h;
        let mut gm = g.clone();
        gm.values[i] -= h;
        let fd = (run(&gp, &lights, X, &f, op.as_ref(), groups, obs).loss
            - run(&gm, &lights, X, &f, op.as_ref(), groups, obs).loss)
            / (2.0 * h);
        // f32 throughout: the loss is about 1e-2, so differences carry ~1e-4 relative noise.
        assert!(
            (fd - grad[i]).abs() <= 2e-2 * scale + 1e-4,
            "value {i}: analytic {} finite difference {fd}",
            grad[i]
        );
    }
}

/// dL/dx through the light directions and distances, on [`plane`].
fn check_point_gradient(groups: Option<&[Vec<usize>]>, obs: &[(f32, f32)]) {
    let g = plane();
    let (_, lights) = setup();
    let f = FitSettings { robust: 0.0, ..fit(NormalKind::Trilinear) };
    let dl_dx = run(&g, &lights, X, &f, None, groups, obs).dl_dx;
    let scale = dl_dx.iter().map(|v| v.abs()).fold(0.0, f32::max) as f64;
    assert!(scale > 0.0);
    for a in 0..3 {
        let h = 1e-4;
        let (mut xp, mut xm) = (X, X);
        xp[a] += h;
        xm[a] -= h;
        let at = |x| run(&g, &lights, x, &f, None, groups, obs).loss as f64;
        let fd = (at(xp) - at(xm)) / (2.0 * h);
        // f32 losses: 2 % of the largest component.
        assert!(
            (fd - dl_dx[a] as f64).abs() <= 2e-2 * scale + 1e-3,
            "axis {a}: analytic {} finite difference {fd}",
            dl_dx[a]
        );
    }
}

/// Intensities the model renders at `X` on [`plane`] (albedo 0.37, every light visible),
/// one per group of `groups` (each the sum of its lights), or one per light without.
fn rendered(lights: &[Light], groups: Option<&[Vec<usize>]>) -> Vec<(f32, f32)> {
    let n = Vector3::new(0.3, -0.2, 0.93).normalize();
    let one = |j: usize| {
        let (d, r) = lights[j].toward(&Vector3::from(X));
        let e = SCALE[j] as f64;
        let f = if r.is_finite() { e / (r * r) } else { e };
        f * n.dot(&d).max(0.0)
    };
    let singles: Vec<Vec<usize>> = (0..lights.len()).map(|j| vec![j]).collect();
    groups
        .unwrap_or(&singles)
        .iter()
        .map(|grp| ((0.37 * grp.iter().map(|&j| one(j)).sum::<f64>()) as f32, 1.0))
        .collect()
}

#[test]
fn grid_gradient_trilinear_normal() {
    check_grid_gradient(NormalKind::Trilinear, None, None, &obs());
}

#[test]
fn grid_gradient_central_normal() {
    check_grid_gradient(NormalKind::Central, None, None, &obs());
}

#[test]
fn grid_gradient_with_visibility() {
    let op = Opacity { sharpness: 40.0, anneal: 1.0, step: 0.06 };
    check_grid_gradient(NormalKind::Central, Some(op), None, &obs());
}

/// Photos lit by several lights: the summed prediction's gradient, with a light shared
/// by two photos, through the normal and through the visibility.
#[test]
fn grid_gradient_grouped_photos() {
    let gs = groups();
    check_grid_gradient(NormalKind::Central, None, Some(&gs), &grouped_obs());
    let op = Opacity { sharpness: 40.0, anneal: 1.0, step: 0.06 };
    check_grid_gradient(NormalKind::Trilinear, Some(op), Some(&gs), &grouped_obs());
}

#[test]
fn point_gradient_on_a_plane() {
    check_point_gradient(None, &obs());
}

#[test]
fn point_gradient_grouped_photos() {
    let gs = groups();
    check_point_gradient(Some(&gs), &grouped_obs());
}

/// One light per group is the same fit as no groups, to the bit.
#[test]
fn singleton_groups_match_no_groups() {
    let (g, lights) = setup();
    let op = Opacity { sharpness: 40.0, anneal: 1.0, step: 0.06 };
    let single: Vec<Vec<usize>> = (0..lights.len()).map(|j| vec![j]).collect();
    let f = fit(NormalKind::Central);
    let a = run(&g, &lights, X, &f, Some(&op), None, &obs());
    let b = run(&g, &lights, X, &f, Some(&op), Some(&single), &obs());
    assert_eq!((a.loss, a.dl_dx, a.grad), (b.loss, b.dl_dx, b.grad));
}

/// The true normal with intensities rendered by the model itself fits exactly (loss 0),
/// whatever the albedo.
#[test]
fn exact_model_has_zero_loss() {
    let (_, lights) = setup();
    let loss =
        run(&plane(), &lights, X, &fit(NormalKind::Trilinear), None, None, &rendered(&lights, None)).loss;
    assert!(loss < 1e-6, "loss {loss}");
}

/// Grouped photos rendered by the model (each the sum of its lights) fit exactly.
#[test]
fn exact_grouped_model_has_zero_loss() {
    let (_, lights) = setup();
    let gs = groups();
    let obs = rendered(&lights, Some(&gs));
    let loss = run(&plane(), &lights, X, &fit(NormalKind::Trilinear), None, Some(&gs), &obs).loss;
    assert!(loss < 1e-6, "loss {loss}");
}

/// The floor plane's offset gradient from its shading: a pixel of the learned floor is fitted
/// with the plane's normal (fixed, so the grid takes nothing through it), and its `dL/dx`
/// reaches the offset through the camera hit ([`super::super::floor::PlaneParams::hit_grad`]),
/// against central differences of the loss in the offset.
#[test]
fn floor_offset_gradient_from_shading() {
    use super::super::floor::{Plane, PlaneParams};
    let (g, lights) = setup();
    let f = FitSettings { robust: 0.0, ..fit(NormalKind::Central) };
    let n = Vector3::new(0.1, -0.05, 1.0).normalize();
    let cam = Vector3::new(0.2, 0.1, 3.0);
    let dir = (Vector3::new(0.15, -0.2, -0.3) - cam).normalize();
    let fixed = [n.x as f32, n.y as f32, n.z as f32];
    let at = |delta: f64| {
        let pl = Plane { n, d: delta };
        let t = pl.hit_t(&cam, &dir).expect("the ray meets the plane");
        let x = cam + dir * t;
        let mut bufs = vec![Vec::new(); lights.len()];
        let mut grad = vec![0.0f32; g.values.len()];
        let (loss, dl_dx) = pixel_fit(
            &g,
            [x.x, x.y, x.z],
            Some(fixed),
            &lights,
            &SCALE,
            None,
            &obs(),
            &f,
            None,
            &mut bufs,
            1.0,
            &mut grad,
        )
        .expect("the floor pixel carries shading");
        assert!(grad.iter().all(|&v| v == 0.0), "a fixed normal takes no grid gradient");
        (loss as f64, dl_dx)
    };
    let delta = n.dot(&Vector3::new(0.0, 0.0, -0.3));
    let (_, dl_dx) = at(delta);
    let gx = Vector3::new(dl_dx[0] as f64, dl_dx[1] as f64, dl_dx[2] as f64);
    let analytic = PlaneParams::new(Plane { n, d: delta }).hit_grad(&cam, &dir, &gx)[2];
    let h = 1e-4;
    let fd = (at(delta + h).0 - at(delta - h).0) / (2.0 * h);
    assert!(analytic.abs() > 1e-3, "a gradient to check: {analytic}");
    // f32 losses: 2 % of the value.
    assert!(
        (fd - analytic).abs() <= 2e-2 * analytic.abs() + 1e-3,
        "analytic {analytic} finite difference {fd}"
    );
}
