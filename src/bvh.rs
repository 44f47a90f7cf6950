//! A bounding volume hierarchy over triangles: closest-hit and any-hit ray queries.
//!
//! Build: recursive object-median split along the longest axis of the centroid bounds, leaves
//! of at most [`LEAF_SIZE`] triangles, nodes stored depth-first (the left child follows its
//! parent). Median splits are within a few tens of per cent of SAH for the small, evenly
//! tessellated meshes the rig renders (10^2 to 10^4 triangles) and need no tuning.
//!
//! Ray-triangle: Moller-Trumbore in f64. A hit needs `t_min < t < t_max`, barycentrics
//! `u, v >= 0`, `u + v <= 1`.

use nalgebra::Vector3;

type V3 = Vector3<f64>;

/// Triangles per leaf at most.
const LEAF_SIZE: usize = 4;
/// Traversal stack depth; a median split of n triangles is log2(n / LEAF_SIZE) deep, so 64
/// covers any mesh that fits in memory.
const STACK_DEPTH: usize = 64;

/// One triangle ready for intersection, with what shading needs.
#[derive(Clone, Copy, Debug)]
pub struct Triangle {
    /// First vertex.
    pub v0: V3,
    /// `v1 - v0`.
    pub e1: V3,
    /// `v2 - v0`.
    pub e2: V3,
    /// Unit geometric normal, `e1 x e2` direction (outward for counter-clockwise winding).
    pub normal: V3,
    /// Base albedo (the world's object material may vary it over object triangles).
    pub albedo: f64,
    /// Caller's tag (which object, pin...).
    pub tag: u32,
}

impl Triangle {
    /// From three vertices; `None` for a degenerate (zero-area) triangle.
    pub fn new(a: V3, b: V3, c: V3, albedo: f64, tag: u32) -> Option<Self> {
        let (e1, e2) = (b - a, c - a);
        let n = e1.cross(&e2);
        let len = n.norm();
        (len > 0.0 && len.is_finite()).then(|| Triangle { v0: a, e1, e2, normal: n / len, albedo, tag })
    }

    /// Ray parameter of the hit, if any, within `(t_min, t_max)`.
    #[inline]
    pub fn intersect(&self, o: &V3, d: &V3, t_min: f64, t_max: f64) -> Option<f64> {
        let p = d.cross(&self.e2);
        let det = self.e1.dot(&p);
        if det == 0.0 {
            return None;
        }
        let inv = 1.0 / det;
        let s = o - self.v0;
        let u = s.dot(&p) * inv;
        if !(0.0..=1.0).contains(&u) {
            return None;
        }
        let q = s.cross(&self.e1);
        let v = d.dot(&q) * inv;
        if v < 0.0 || u + v > 1.0 {
            return None;
        }
        let t = self.e2.dot(&q) * inv;
        (t > t_min && t < t_max).then_some(t)
    }

    fn bounds(&self) -> (V3, V3) {
        let (a, b, c) = (self.v0, self.v0 + self.e1, self.v0 + self.e2);
        (a.inf(&b).inf(&c), a.sup(&b).sup(&c))
    }
}

#[derive(Clone, Copy, Debug)]
struct Node {
    lo: V3,
    hi: V3,
    /// Leaf: first triangle; interior: index of the right child (left is the next node).
    index: u32,
    /// Triangles in a leaf; 0 for an interior node.
    count: u32,
}

/// The hierarchy; owns its triangles (reordered).
#[derive(Clone, Debug)]
pub struct Bvh {
    nodes: Vec<Node>,
    tris: Vec<Triangle>,
}

/// Precomputed per-ray values for the slab test.
struct RayBox {
    o: V3,
    inv: V3,
}

impl RayBox {
    fn new(o: &V3, d: &V3) -> Self {
        RayBox { o: *o, inv: V3::new(1.0 / d.x, 1.0 / d.y, 1.0 / d.z) }
    }

    /// Entry parameter of the ray into the box, when it enters before `t_max`.
    #[inline]
    fn enter(&self, lo: &V3, hi: &V3, t_max: f64) -> Option<f64> {
        let mut t0 = 0.0f64;
        let mut t1 = t_max;
        for a in 0..3 {
            let ta = (lo[a] - self.o[a]) * self.inv[a];
            let tb = (hi[a] - self.o[a]) * self.inv[a];
            // f64::min/max drop a NaN (0 * inf on a slab face), which keeps the test conservative.
            t0 = t0.max(ta.min(tb));
            t1 = t1.min(ta.max(tb));
        }
        (t0 <= t1).then_some(t0)
    }
}

impl Bvh {
    /// Builds the hierarchy (an empty list gives an empty tree that nothing hits).
    pub fn new(tris: Vec<Triangle>) -> Self {
        let mut bvh = Bvh { nodes: Vec::with_capacity(2 * tris.len() / LEAF_SIZE + 1), tris };
        if !bvh.tris.is_empty() {
            let n = bvh.tris.len();
            bvh.build(0, n);
        }
        bvh
    }

    /// Number of triangles.
    pub fn len(&self) -> usize {
        self.tris.len()
    }

    /// True without triangles.
    pub fn is_empty(&self) -> bool {
        self.tris.is_empty()
    }

    fn build(&mut self, first: usize, end: usize) -> usize {
        let (mut lo, mut hi) = (V3::repeat(f64::INFINITY), V3::repeat(f64::NEG_INFINITY));
        let (mut clo, mut chi) = (lo, hi);
        for t in &self.tris[first..end] {
            let (a, b) = t.bounds();
            lo = lo.inf(&a);
            hi = hi.sup(&b);
            let c = (a + b) * 0.5;
            clo = clo.inf(&c);
            chi = chi.sup(&c);
        }
        let me = self.nodes.len();
        self.nodes.push(Node { lo, hi, index: first as u32, count: (end - first) as u32 });
        let ext = chi - clo;
        let axis = if ext.x >= ext.y && ext.x >= ext.z {
            0
        } else if ext.y >= ext.z {
            1
        } else {
            2
        };
        if end - first <= LEAF_SIZE || ext[axis] <= 0.0 {
            return me;
        }
        let mid = first + (end - first) / 2;
        let key = |t: &Triangle| {
            let (a, b) = t.bounds();
            a[axis] + b[axis]
        };
        self.tris[first..end].select_nth_unstable_by(mid - first, |p, q| key(p).total_cmp(&key(q)));
        self.build(first, mid);
        let right = self.build(mid, end);
        self.nodes[me].index = right as u32;
        self.nodes[me].count = 0;
        me
    }

    /// The nearest hit with `t_min < t < t_max`: its parameter and triangle.
    pub fn closest(&self, o: &V3, d: &V3, t_min: f64, t_max: f64) -> Option<(f64, &Triangle)> {
        if self.nodes.is_empty() {
            return None;
        }
        let rb = RayBox::new(o, d);
        let mut best: Option<(f64, u32)> = None;
        let mut t_far = t_max;
        let mut stack = [0u32; STACK_DEPTH];
        let mut sp = 0usize;
        let mut node = 0usize;
        rb.enter(&self.nodes[0].lo, &self.nodes[0].hi, t_far)?;
        loop {
            let n = self.nodes[node];
            if n.count > 0 {
                let f = n.index as usize;
                for (i, t) in self.tris[f..f + n.count as usize].iter().enumerate() {
                    if let Some(th) = t.intersect(o, d, t_min, t_far) {
                        t_far = th;
                        best = Some((th, (f + i) as u32));
                    }
                }
            } else {
                let (l, r) = (node + 1, n.index as usize);
                let tl = rb.enter(&self.nodes[l].lo, &self.nodes[l].hi, t_far);
                let tr = rb.enter(&self.nodes[r].lo, &self.nodes[r].hi, t_far);
                match (tl, tr) {
                    (Some(a), Some(b)) => {
                        let (near, far) = if a <= b { (l, r) } else { (r, l) };
                        if sp < STACK_DEPTH {
                            stack[sp] = far as u32;
                            sp += 1;
                        }
                        node = near;
                        continue;
                    }
                    (Some(_), None) => {
                        node = l;
                        continue;
                    }
                    (None, Some(_)) => {
                        node = r;
                        continue;
                    }
                    (None, None) => {}
                }
            }
            // Pop the next subtree that can still hold a nearer hit.
            loop {
                if sp == 0 {
                    return best.map(|(t, i)| (t, &self.tris[i as usize]));
                }
                sp -= 1;
                let c = stack[sp] as usize;
                if rb.enter(&self.nodes[c].lo, &self.nodes[c].hi, t_far).is_some() {
                    node = c;
                    break;
                }
            }
        }
    }

    /// True when anything is hit with `t_min < t < t_max` (shadow rays).
    pub fn any_hit(&self, o: &V3, d: &V3, t_min: f64, t_max: f64) -> bool {
        if self.nodes.is_empty() {
            return false;
        }
        let rb = RayBox::new(o, d);
        let mut stack = [0u32; STACK_DEPTH];
        let mut sp = 1usize;
        while sp > 0 {
            sp -= 1;
            let idx = stack[sp] as usize;
            let n = self.nodes[idx];
            if rb.enter(&n.lo, &n.hi, t_max).is_none() {
                continue;
            }
            if n.count > 0 {
                let f = n.index as usize;
                if self.tris[f..f + n.count as usize]
                    .iter()
                    .any(|t| t.intersect(o, d, t_min, t_max).is_some())
                {
                    return true;
                }
            } else if sp + 2 <= STACK_DEPTH {
                // Depth-first layout: the left child directly follows its parent.
                stack[sp] = n.index;
                stack[sp + 1] = (idx + 1) as u32;
                sp += 2;
            }
        }
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A deterministic soup of small triangles in the unit cube.
    fn soup(n: usize) -> Vec<Triangle> {
        let mut x = 0x9e37_79b9_7f4a_7c15u64;
        let mut r = move || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            (x >> 11) as f64 / (1u64 << 53) as f64
        };
        (0..n)
            .filter_map(|i| {
                let c = V3::new(r(), r(), r());
                let a = c + V3::new(r(), r(), r()) * 0.1;
                let b = c + V3::new(r(), r(), r()) * 0.1;
                Triangle::new(c, a, b, 0.5, i as u32)
            })
            .collect()
    }

    #[test]
    fn bvh_matches_brute_force() {
        let tris = soup(500);
        let bvh = Bvh::new(tris.clone());
        let mut hits = 0;
        for k in 0..400 {
            let f = k as f64;
            let o = V3::new(-0.5, (f * 0.37).sin() * 0.5 + 0.5, (f * 0.71).cos() * 0.5 + 0.5);
            let d = V3::new(1.0, (f * 0.13).sin() * 0.3, (f * 0.29).cos() * 0.3).normalize();
            let brute = tris
                .iter()
                .filter_map(|t| t.intersect(&o, &d, 0.0, f64::INFINITY).map(|th| (th, t.tag)))
                .min_by(|a, b| a.0.total_cmp(&b.0));
            let got = bvh.closest(&o, &d, 0.0, f64::INFINITY).map(|(th, t)| (th, t.tag));
            assert_eq!(brute, got, "ray {k}");
            assert_eq!(brute.is_some(), bvh.any_hit(&o, &d, 0.0, f64::INFINITY));
            if let Some((th, _)) = brute {
                hits += 1;
                assert!(
                    !bvh.any_hit(&o, &d, 0.0, th * (1.0 - 1e-12))
                        || tris.iter().any(|t| t.intersect(&o, &d, 0.0, th * (1.0 - 1e-12)).is_some())
                );
            }
        }
        assert!(hits > 50, "the test rays should mostly hit ({hits})");
    }
}
