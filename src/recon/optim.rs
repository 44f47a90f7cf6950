//! Adam on the grid values.

use rayon::prelude::*;

/// Adam state for the grid values.
pub(crate) struct Adam {
    pub(crate) m: Vec<f32>,
    pub(crate) v: Vec<f32>,
    pub(crate) t: i32,
}

impl Adam {
    pub(crate) fn new(n: usize) -> Self {
        Self { m: vec![0.0; n], v: vec![0.0; n], t: 0 }
    }

    pub(crate) fn step(&mut self, x: &mut [f32], g: &[f32], lr: f32) {
        const B1: f32 = 0.9;
        const B2: f32 = 0.99;
        // Gradients here are per metre of SDF, tiny in absolute terms: keep eps far below them.
        const EPS: f32 = 1e-20;
        self.t += 1;
        let (c1, c2) = (1.0 - B1.powi(self.t), 1.0 - B2.powi(self.t));
        x.par_iter_mut().zip(self.m.par_iter_mut().zip(self.v.par_iter_mut())).zip(g.par_iter()).for_each(
            |((x, (m, v)), &g)| {
                *m = B1 * *m + (1.0 - B1) * g;
                *v = B2 * *v + (1.0 - B2) * g * g;
                let mh = *m / c1;
                let vh = *v / c2;
                *x -= lr * mh / (vh.sqrt() + EPS);
            },
        );
    }
}
