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

fn loss_at(g: &SdfGrid, lights: &[Light], x: [f64; 3], f: &FitSettings, op: Option<&Opacity>) -> f32 {
    loss_with(g, lights, x, f, op, None, &obs())
}

fn loss_with(
    g: &SdfGrid,
    lights: &[Light],
    x: [f64; 3],
    f: &FitSettings,
    op: Option<&Opacity>,
    groups: Option<&[Vec<usize>]>,
    obs: &[(f32, f32)],
) -> f32 {
    let mut bufs = vec![Vec::new(); lights.len()];
    let mut scratch = vec![0.0; g.values.len()];
    pixel_fit(g, x, lights, &[1.0, 0.8, 1.2, 0.5, 1.0], groups, obs, f, op, &mut bufs, 0.0, &mut scratch)
        .unwrap()
        .0
}

/// dL/dθ at fixed x, against central differences of the loss in each touched value.
/// The robust weights are constants of the step, so the finite difference is taken with
/// the reweighting off.
fn check_grid_gradient(normal: NormalKind, op: Option<Opacity>) {
    check_grid_gradient_of(normal, op, None, &obs());
}

fn check_grid_gradient_of(
    normal: NormalKind,
    op: Option<Opacity>,
    groups: Option<&[Vec<usize>]>,
    obs: &[(f32, f32)],
) {
    let (g, lights) = setup();
    let f = FitSettings { robust: 0.0, ..fit(normal) };
    let mut bufs = vec![Vec::new(); lights.len()];
    let mut grad = vec![0.0f32; g.values.len()];
    pixel_fit(
        &g,
        X,
        &lights,
        &[1.0, 0.8, 1.2, 0.5, 1.0],
        groups,
        obs,
        &f,
        op.as_ref(),
        &mut bufs,
        1.0,
        &mut grad,
    )
    .unwrap();
    let touched: Vec<usize> = (0..grad.len()).filter(|&i| grad[i] != 0.0).collect();
    assert!(touched.len() >= 8, "only {} values touched", touched.len());
    let scale = touched.iter().map(|&i| grad[i].abs()).fold(0.0, f32::max);
    for &i in &touched {
        let h = 1e-3f32;
        let mut gp = g.clone();
        gp.values[i] += h;
        let mut gm = g.clone();
        gm.values[i] -= h;
        let fd = (loss_with(&gp, &lights, X, &f, op.as_ref(), groups, obs)
            - loss_with(&gm, &lights, X, &f, op.as_ref(), groups, obs))
            / (2.0 * h);
        // f32 throughout: the loss is about 1e-2, so differences carry ~1e-4 relative noise.
        assert!(
            (fd - grad[i]).abs() <= 2e-2 * scale + 1e-4,
            "value {i}: analytic {} finite difference {fd}",
            grad[i]
        );
    }
}

#[test]
fn grid_gradient_trilinear_normal() {
    check_grid_gradient(NormalKind::Trilinear, None);
}

#[test]
fn grid_gradient_central_normal() {
    check_grid_gradient(NormalKind::Central, None);
}

#[test]
fn grid_gradient_with_visibility() {
    let op = Opacity { sharpness: 40.0, anneal: 1.0, step: 0.06 };
    check_grid_gradient(NormalKind::Central, Some(op));
}

/// Photos lit by several lights: the summed prediction's gradient, with a light shared
/// by two photos, through the normal and through the visibility.
#[test]
fn grid_gradient_grouped_photos() {
    let gs = groups();
    check_grid_gradient_of(NormalKind::Central, None, Some(&gs), &grouped_obs());
    let op = Opacity { sharpness: 40.0, anneal: 1.0, step: 0.06 };
    check_grid_gradient_of(NormalKind::Trilinear, Some(op), Some(&gs), &grouped_obs());
}

/// dL/dx of grouped photos, on a linear field (as [`point_gradient_on_a_plane`]).
#[test]
fn point_gradient_grouped_photos() {
    let g = SdfGrid::from_fn([-1.0, -1.0, -1.0], 0.125, [24, 24, 24], 4.0, "board", |p| {
        (0.3 * p[0] - 0.2 * p[1] + 0.93 * p[2] - 0.1) as f32
    });
    let (_, lights) = setup();
    let gs = groups();
    let f = FitSettings { robust: 0.0, ..fit(NormalKind::Trilinear) };
    let mut bufs = vec![Vec::new(); lights.len()];
    let mut grad = vec![0.0f32; g.values.len()];
    let (_, dl_dx) = pixel_fit(
        &g,
        X,
        &lights,
        &[1.0, 0.8, 1.2, 0.5, 1.0],
        Some(&gs),
        &grouped_obs(),
        &f,
        None,
        &mut bufs,
        1.0,
        &mut grad,
    )
    .unwrap();
    let scale = dl_dx.iter().map(|v| v.abs()).fold(0.0, f32::max) as f64;
    assert!(scale > 0.0);
    for a in 0..3 {
        let h = 1e-4;
        let (mut xp, mut xm) = (X, X);
        xp[a] += h;
        xm[a] -= h;
        let at = |x| loss_with(&g, &lights, x, &f, None, Some(&gs), &grouped_obs()) as f64;
        let fd = (at(xp) - at(xm)) / (2.0 * h);
        // As in point_gradient_on_a_plane: f32 losses, so 2 % of the largest component.
        assert!(
            (fd - dl_dx[a] as f64).abs() <= 2e-2 * scale + 1e-3,
            "axis {a}: analytic {} finite difference {fd}",
            dl_dx[a]
        );
    }
}

/// One light per group is the same fit as no groups, to the bit.
#[test]
fn singleton_groups_match_no_groups() {
    let (g, lights) = setup();
    let op = Opacity { sharpness: 40.0, anneal: 1.0, step: 0.06 };
    let single: Vec<Vec<usize>> = (0..lights.len()).map(|j| vec![j]).collect();
    let run = |groups: Option<&[Vec<usize>]>| {
        let mut bufs = vec![Vec::new(); lights.len()];
        let mut grad = vec![0.0f32; g.values.len()];
        let (loss, dx) = pixel_fit(
            &g,
            X,
            &lights,
            &[1.0, 0.8, 1.2, 0.5, 1.0],
            groups,
            &obs(),
            &fit(NormalKind::Central),
            Some(&op),
            &mut bufs,
            1.0,
            &mut grad,
        )
        .unwrap();
        (loss, dx, grad)
    };
    assert_eq!(run(None), run(Some(&single)));
}

/// Grouped photos rendered by the model (each the sum of its lights) fit exactly.
#[test]
fn exact_grouped_model_has_zero_loss() {
    let g = SdfGrid::from_fn([-1.0, -1.0, -1.0], 0.125, [24, 24, 24], 4.0, "board", |p| {
        (0.3 * p[0] - 0.2 * p[1] + 0.93 * p[2] - 0.1) as f32
    });
    let (_, lights) = setup();
    let n = Vector3::new(0.3, -0.2, 0.93).normalize();
    let scale = [1.0, 0.8, 1.2, 0.5, 1.0];
    let one = |j: usize| {
        let (d, r) = lights[j].toward(&Vector3::from(X));
        let f = if r.is_finite() { scale[j] / (r * r) } else { scale[j] };
        f * n.dot(&d).max(0.0)
    };
    let gs = groups();
    let obs: Vec<(f32, f32)> =
        gs.iter().map(|grp| ((0.37 * grp.iter().map(|&j| one(j)).sum::<f64>()) as f32, 1.0)).collect();
    let scale32 = scale.map(|v| v as f32);
    let mut bufs = vec![Vec::new(); lights.len()];
    let mut grad = vec![0.0f32; g.values.len()];
    let (loss, _) = pixel_fit(
        &g,
        X,
        &lights,
        &scale32,
        Some(&gs),
        &obs,
        &fit(NormalKind::Trilinear),
        None,
        &mut bufs,
        1.0,
        &mut grad,
    )
    .unwrap();
    assert!(loss < 1e-6, "loss {loss}");
}

/// dL/dx through the light directions and distances, on a linear field (constant normal,
/// so the dropped second-derivative term is exactly zero).
#[test]
fn point_gradient_on_a_plane() {
    let g = SdfGrid::from_fn([-1.0, -1.0, -1.0], 0.125, [24, 24, 24], 4.0, "board", |p| {
        (0.3 * p[0] - 0.2 * p[1] + 0.93 * p[2] - 0.1) as f32
    });
    let (_, lights) = setup();
    let f = FitSettings { robust: 0.0, ..fit(NormalKind::Trilinear) };
    let mut bufs = vec![Vec::new(); lights.len()];
    let mut grad = vec![0.0f32; g.values.len()];
    let (_, dl_dx) = pixel_fit(
        &g,
        X,
        &lights,
        &[1.0, 0.8, 1.2, 0.5, 1.0],
        None,
        &obs(),
        &f,
        None,
        &mut bufs,
        1.0,
        &mut grad,
    )
    .unwrap();
    for a in 0..3 {
        let h = 1e-4;
        let (mut xp, mut xm) = (X, X);
        xp[a] += h;
        xm[a] -= h;
        let fd = (loss_at(&g, &lights, xp, &f, None) as f64 - loss_at(&g, &lights, xm, &f, None) as f64)
            / (2.0 * h);
        assert!(
            (fd - dl_dx[a] as f64).abs()
                <= 2e-2 * dl_dx.iter().map(|v| v.abs()).fold(0.0, f32::max) as f64 + 1e-3,
            "axis {a}: analytic {} finite difference {fd}",
            dl_dx[a]
        );
    }
}

/// The true normal with intensities rendered by the model itself fits exactly (loss 0),
/// whatever the albedo.
#[test]
fn exact_model_has_zero_loss() {
    let g = SdfGrid::from_fn([-1.0, -1.0, -1.0], 0.125, [24, 24, 24], 4.0, "board", |p| {
        (0.3 * p[0] - 0.2 * p[1] + 0.93 * p[2] - 0.1) as f32
    });
    let (_, lights) = setup();
    let n = Vector3::new(0.3, -0.2, 0.93).normalize();
    let scale = [1.0, 0.8, 1.2, 0.5, 1.0];
    let obs: Vec<(f32, f32)> = lights
        .iter()
        .zip(scale)
        .map(|(l, e)| {
            let (d, r) = l.toward(&Vector3::from(X));
            let f = if r.is_finite() { e as f64 / (r * r) } else { e as f64 };
            ((0.37 * f * n.dot(&d).max(0.0)) as f32, 1.0)
        })
        .collect();
    let mut bufs = vec![Vec::new(); lights.len()];
    let mut grad = vec![0.0f32; g.values.len()];
    let (loss, _) = pixel_fit(
        &g,
        X,
        &lights,
        &scale,
        None,
        &obs,
        &fit(NormalKind::Trilinear),
        None,
        &mut bufs,
        1.0,
        &mut grad,
    )
    .unwrap();
    assert!(loss < 1e-6, "loss {loss}");
}
