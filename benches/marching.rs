//! Marching cubes on 256^3 sparse grids (sphere, torus): time, stored blocks, memory.
//!
//! `cargo bench --bench marching` (add `-- --threads N` to pin rayon's pool). Memory is
//! measured by a counting global allocator: the peak of live heap bytes *during extraction*,
//! above what was live before it, so the grid itself is not counted. A dense 256^3 f32 grid
//! would be 64 MiB by itself.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use umbra::export::maps::render_maps;
use umbra::export::marching::{extract, Clip, Field};
use umbra::geom::{CameraModel, Pose};
use umbra::recon::grid::SdfGrid;
use umbra::rig::{Ground, Rig};

/// An analytic signed distance function.
type Sdf = dyn Fn([f64; 3]) -> f32 + Sync;

struct Counting;

static LIVE: AtomicUsize = AtomicUsize::new(0);
static PEAK: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        let p = unsafe { System.alloc(l) };
        if !p.is_null() {
            let now = LIVE.fetch_add(l.size(), Ordering::Relaxed) + l.size();
            PEAK.fetch_max(now, Ordering::Relaxed);
        }
        p
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        unsafe { System.dealloc(p, l) };
        LIVE.fetch_sub(l.size(), Ordering::Relaxed);
    }
}

#[global_allocator]
static A: Counting = Counting;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if let Some(i) = args.iter().position(|a| a == "--threads") {
        let n: usize = args.get(i + 1).and_then(|s| s.parse().ok()).unwrap_or(2);
        let _ = rayon::ThreadPoolBuilder::new().num_threads(n).build_global();
    }
    println!("threads {}", rayon::current_num_threads());
    let n = 256;
    let voxel = 2.0 / (n - 1) as f64;
    let shapes: [(&str, Box<Sdf>); 2] = [
        (
            "sphere r 0.8",
            Box::new(|p: [f64; 3]| ((p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt() - 0.8) as f32),
        ),
        (
            "torus 0.6/0.25",
            Box::new(|p: [f64; 3]| {
                let q = (p[0] * p[0] + p[1] * p[1]).sqrt() - 0.6;
                ((q * q + p[2] * p[2]).sqrt() - 0.25) as f32
            }),
        ),
    ];
    for (name, f) in shapes.iter() {
        let grid = SdfGrid::from_fn([-1.0; 3], voxel, [n; 3], (3.0 * voxel) as f32, "board", f);
        let grid_bytes = grid.values.len() * 4 + grid.block_table.len() * 4;
        let field = Field::new(&grid, Clip::None);
        // Warm-up builds the case table and the thread pool.
        let _ = extract(&field);
        let mut times = Vec::new();
        let mut peak_extra = 0;
        let mut out = None;
        for _ in 0..5 {
            let before = LIVE.load(Ordering::Relaxed);
            PEAK.store(before, Ordering::Relaxed);
            let t = Instant::now();
            let r = extract(&field);
            times.push(t.elapsed().as_secs_f64());
            peak_extra = PEAK.load(Ordering::Relaxed) - before;
            out = Some(r);
        }
        times.sort_by(|a, b| a.total_cmp(b));
        let Some((mesh, stats)) = out else { return };
        let mesh_bytes = mesh.positions.len() * 48 + mesh.triangles.len() * 12;
        println!(
            "{name:15} {n}^3: stored blocks {} of {} ({:.1} %), grid {:.2} MiB; active blocks {}, \
             surface cells {}; {} vertices, {} triangles; extract median {:.3} s (min {:.3}); \
             peak extra heap {:.2} MiB (output mesh {:.2} MiB)",
            grid.stored_blocks(),
            grid.block_table.len(),
            100.0 * grid.stored_blocks() as f64 / grid.block_table.len() as f64,
            grid_bytes as f64 / (1 << 20) as f64,
            stats.active_blocks,
            stats.surface_cells,
            mesh.positions.len(),
            mesh.triangles.len(),
            times[times.len() / 2],
            times[0],
            peak_extra as f64 / (1 << 20) as f64,
            mesh_bytes as f64 / (1 << 20) as f64,
        );
    }
    // Depth and normal maps of a 1280 x 960 view of the sphere grid, 2.5 m away (camera frame
    // as world: the grid is moved in front of the camera).
    let grid = SdfGrid::from_fn([-1.0, -1.0, 1.5], voxel, [n; 3], (3.0 * voxel) as f32, "camera", |p| {
        ((p[0] * p[0] + p[1] * p[1] + (p[2] - 2.5).powi(2)).sqrt() - 0.8) as f32
    });
    let rig = Rig {
        camera: CameraModel::pinhole(1280, 960, 1000.0, 1000.0, 639.5, 479.5),
        cam_from_world: Pose::identity(),
        has_board: false,
        ground: Ground::None,
        lights: vec![],
        bound: None,
    };
    let t = Instant::now();
    let maps = render_maps(
        &Field::new(&grid, Clip::None),
        &rig,
        umbra::export::maps::NORMAL_STEP_SHADOWS * grid.voxel,
        0.0,
    );
    let hits = maps.depth_m.iter().filter(|&&d| d > 0.0).count();
    println!("maps 1280x960 of the 256^3 sphere: {hits} surface pixels, {:.3} s", t.elapsed().as_secs_f64());
}
