//! The report's 3D mesh viewer: a small hand-written WebGL 1 page script (orbit by dragging,
//! zoom with the wheel or a pinch, double-click to reset) over the mesh embedded in the page.
//!
//! The mesh travels as one base64 block in `<script type="application/octet-stream"
//! id="mesh-data">`: `3 n_vertices` little-endian `u16` positions, quantised over the mesh's
//! bounding box (`X = lo + q / 65535 * extent`, one extent for the three axes so the shape
//! keeps its proportions), zero-padded to a multiple of 4 bytes, then `3 n_triangles`
//! little-endian `u32` vertex indices. The attributes `data-vertices`, `data-triangles`,
//! `data-lo` (metres, world frame) and `data-extent` (metres) say how to read it. A 16-bit
//! step is `extent / 65535`: 2.5 um on a 0.16 m object, far below a voxel.
//!
//! Meshes above [`MAX_TRIANGLES`] are decimated first by vertex clustering ([`decimate`]):
//! vertices are merged per cell of a cubic grid over the bounding box (each cell's vertex at
//! the mean of its members), triangles whose corners fall in fewer than three cells vanish,
//! and the grid is coarsened until the triangle count fits.

use std::collections::{HashMap, HashSet};
use std::fmt::Write as _;

use super::base64;
use crate::mesh::Mesh;

/// Most triangles embedded (about 0.5 MB of base64 at 12 bytes per triangle and 6 per vertex).
pub const MAX_TRIANGLES: usize = 40_000;

/// `mesh` with at most `max_triangles` triangles (the mesh itself when it has no more).
pub fn decimate(mesh: &Mesh, max_triangles: usize) -> Mesh {
    if mesh.triangles.len() <= max_triangles || mesh.positions.is_empty() {
        return mesh.clone();
    }
    let (lo, extent) = bounding_box(mesh);
    // Start near the mesh's own resolution (a closed surface of T triangles spans about
    // sqrt(T / 2) vertices along its longest axis) and coarsen by 15 % per try.
    let mut cells = ((mesh.triangles.len() as f64 / 2.0).sqrt() as usize).max(4);
    loop {
        let m = cluster(mesh, lo, extent, cells);
        if m.triangles.len() <= max_triangles || cells <= 4 {
            return m;
        }
        cells = (cells as f64 * 0.85) as usize;
    }
}

/// Lower corner (metres) and largest side of the mesh's bounding box.
fn bounding_box(mesh: &Mesh) -> ([f64; 3], f64) {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for p in &mesh.positions {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    let extent = (0..3).map(|k| hi[k] - lo[k]).fold(0.0, f64::max).max(1e-12);
    (lo, extent)
}

/// Vertex clustering on a grid of `cells` along the bounding box's largest side.
fn cluster(mesh: &Mesh, lo: [f64; 3], extent: f64, cells: usize) -> Mesh {
    let s = cells as f64 / extent;
    let mut id_of_cell: HashMap<[i64; 3], u32> = HashMap::new();
    let mut sums: Vec<([f64; 3], f64)> = Vec::new();
    let ids: Vec<u32> = mesh
        .positions
        .iter()
        .map(|p| {
            let key = [0, 1, 2].map(|k| ((p[k] - lo[k]) * s).floor() as i64);
            let id = *id_of_cell.entry(key).or_insert_with(|| {
                sums.push(([0.0; 3], 0.0));
                (sums.len() - 1) as u32
            });
            let e = &mut sums[id as usize];
            for k in 0..3 {
                e.0[k] += p[k];
            }
            e.1 += 1.0;
            id
        })
        .collect();
    let positions = sums.iter().map(|(p, n)| p.map(|c| c / n)).collect();
    let mut seen = HashSet::new();
    let triangles = mesh
        .triangles
        .iter()
        .filter_map(|t| {
            let c = t.map(|i| ids[i as usize]);
            if c[0] == c[1] || c[1] == c[2] || c[0] == c[2] {
                return None;
            }
            let mut key = c;
            key.sort_unstable();
            seen.insert(key).then_some(c)
        })
        .collect();
    Mesh { positions, normals: Vec::new(), triangles }
}

/// The embedded data block of `mesh` (module doc), as base64, with its box.
fn encode(mesh: &Mesh) -> (String, [f64; 3], f64) {
    let (lo, extent) = bounding_box(mesh);
    let mut bytes = Vec::with_capacity(mesh.positions.len() * 6 + 4 + mesh.triangles.len() * 12);
    for p in &mesh.positions {
        for k in 0..3 {
            let q = ((p[k] - lo[k]) / extent * 65535.0).round().clamp(0.0, 65535.0) as u16;
            bytes.extend_from_slice(&q.to_le_bytes());
        }
    }
    while bytes.len() % 4 != 0 {
        bytes.push(0);
    }
    for t in &mesh.triangles {
        for i in t {
            bytes.extend_from_slice(&i.to_le_bytes());
        }
    }
    (base64(&bytes), lo, extent)
}

/// The viewer: a canvas, the still `poster` (a PNG data URI shown until WebGL draws, and
/// instead of it where WebGL is missing), the mesh data and the script.
pub fn html(mesh: &Mesh, poster: &str, caption: &str) -> String {
    let shown = decimate(mesh, MAX_TRIANGLES);
    let (data, lo, extent) = encode(&shown);
    let note = if shown.triangles.len() < mesh.triangles.len() {
        format!(
            "; shown decimated to {} triangles by vertex clustering (mesh.obj has them all)",
            shown.triangles.len()
        )
    } else {
        String::new()
    };
    let mut h = String::new();
    let _ = write!(
        h,
        r#"<figure class="viewer"><canvas id="mesh-view" style="display:none"></canvas><img id="mesh-poster" src="{poster}" alt="the mesh"><figcaption>{caption}{note}. Drag to turn, wheel or pinch to zoom, double-click to reset.</figcaption></figure>
<script type="application/octet-stream" id="mesh-data" data-vertices="{}" data-triangles="{}" data-lo="{:.6},{:.6},{:.6}" data-extent="{:.6}">{data}</script>
<script>{SCRIPT}</script>"#,
        shown.positions.len(),
        shown.triangles.len(),
        lo[0],
        lo[1],
        lo[2],
        extent,
    );
    h
}

/// The viewer's script (WebGL 1 with `OES_element_index_uint`; world z is up on screen).
const SCRIPT: &str = r#"(function(){
var el=document.getElementById('mesh-data'),cv=document.getElementById('mesh-view'),po=document.getElementById('mesh-poster');
var gl=cv.getContext('webgl',{antialias:true});if(!gl||!gl.getExtension('OES_element_index_uint'))return;
var nv=+el.dataset.vertices,nt=+el.dataset.triangles,lo=el.dataset.lo.split(',').map(Number),ext=+el.dataset.extent;
var s=atob(el.textContent.trim()),b=new Uint8Array(s.length);for(var i=0;i<s.length;i++)b[i]=s.charCodeAt(i);
var q=new Uint16Array(b.buffer,0,3*nv),off=Math.ceil(6*nv/4)*4,ix=new Uint32Array(b.buffer,off,3*nt);
var P=new Float32Array(3*nv),N=new Float32Array(3*nv),k;
for(i=0;i<3*nv;i++)P[i]=lo[i%3]+q[i]/65535*ext;
var c=[0,0,0];for(i=0;i<nv;i++)for(k=0;k<3;k++)c[k]+=P[3*i+k]/nv;
var r=0;for(i=0;i<nv;i++){var d=0;for(k=0;k<3;k++){P[3*i+k]-=c[k];d+=P[3*i+k]*P[3*i+k];}r=Math.max(r,d);}r=Math.sqrt(r)||1;
for(i=0;i<3*nv;i++)P[i]/=r;
for(i=0;i<nt;i++){var a=ix[3*i],e=ix[3*i+1],f=ix[3*i+2],u=[],v=[];for(k=0;k<3;k++){u[k]=P[3*e+k]-P[3*a+k];v[k]=P[3*f+k]-P[3*a+k];}
var n=[u[1]*v[2]-u[2]*v[1],u[2]*v[0]-u[0]*v[2],u[0]*v[1]-u[1]*v[0]];for(k=0;k<3;k++){N[3*a+k]+=n[k];N[3*e+k]+=n[k];N[3*f+k]+=n[k];}}
function sh(t,src){var o=gl.createShader(t);gl.shaderSource(o,src);gl.compileShader(o);return o;}
var pr=gl.createProgram();
gl.attachShader(pr,sh(gl.VERTEX_SHADER,'attribute vec3 p;attribute vec3 n;uniform mat4 m;uniform mat3 r;varying vec3 w;void main(){w=r*n;gl_Position=m*vec4(p,1.0);}'));
gl.attachShader(pr,sh(gl.FRAGMENT_SHADER,'precision mediump float;varying vec3 w;void main(){vec3 n=normalize(w);if(!gl_FrontFacing)n=-n;float d=max(dot(n,normalize(vec3(0.35,0.6,1.0))),0.0);float h=pow(max(dot(n,normalize(vec3(0.2,0.35,1.0))),0.0),24.0);gl_FragColor=vec4(vec3(0.80,0.66,0.45)*(0.22+0.78*d)+0.15*h,1.0);}'));
gl.linkProgram(pr);if(!gl.getProgramParameter(pr,gl.LINK_STATUS))return;gl.useProgram(pr);
function buf(t,a){var o=gl.createBuffer();gl.bindBuffer(t,o);gl.bufferData(t,a,gl.STATIC_DRAW);return o;}
buf(gl.ARRAY_BUFFER,P);var lp=gl.getAttribLocation(pr,'p');gl.enableVertexAttribArray(lp);gl.vertexAttribPointer(lp,3,gl.FLOAT,false,0,0);
buf(gl.ARRAY_BUFFER,N);var ln=gl.getAttribLocation(pr,'n');gl.enableVertexAttribArray(ln);gl.vertexAttribPointer(ln,3,gl.FLOAT,false,0,0);
buf(gl.ELEMENT_ARRAY_BUFFER,ix);
var um=gl.getUniformLocation(pr,'m'),ur=gl.getUniformLocation(pr,'r');
var A0=-2.2,E0=0.45,D0=3.6,az=A0,el=E0,dist=D0,queued=false;
function draw(){queued=false;var dp=window.devicePixelRatio||1,W=cv.clientWidth,H=cv.clientHeight;
if(cv.width!=Math.round(W*dp)||cv.height!=Math.round(H*dp)){cv.width=Math.round(W*dp);cv.height=Math.round(H*dp);}
gl.viewport(0,0,cv.width,cv.height);gl.clearColor(0.94,0.94,0.96,1);gl.clear(gl.COLOR_BUFFER_BIT|gl.DEPTH_BUFFER_BIT);gl.enable(gl.DEPTH_TEST);
var ce=Math.cos(el),e=[dist*ce*Math.cos(az),dist*ce*Math.sin(az),dist*Math.sin(el)];
var f=[-e[0]/dist,-e[1]/dist,-e[2]/dist],x=[f[1],-f[0],0],l=Math.hypot(x[0],x[1]);x=[x[0]/l,x[1]/l,0];
var y=[x[1]*f[2]-x[2]*f[1],x[2]*f[0]-x[0]*f[2],x[0]*f[1]-x[1]*f[0]];
var V=[[x[0],x[1],x[2],-(x[0]*e[0]+x[1]*e[1])],[y[0],y[1],y[2],-(y[0]*e[0]+y[1]*e[1]+y[2]*e[2])],[-f[0],-f[1],-f[2],f[0]*e[0]+f[1]*e[1]+f[2]*e[2]]];
var t=1/Math.tan(0.3),asp=cv.width/Math.max(cv.height,1),zn=Math.max(dist-1.5,0.01),zf=dist+1.5;
var Pm=[[t/asp,0,0,0],[0,t,0,0],[0,0,(zf+zn)/(zn-zf),2*zf*zn/(zn-zf)],[0,0,-1,0]];
var M=new Float32Array(16),R=new Float32Array(9),a,bb,kk;
for(a=0;a<4;a++)for(bb=0;bb<4;bb++){var sum=0;for(kk=0;kk<3;kk++)sum+=Pm[a][kk]*V[kk][bb];if(bb==3)sum+=Pm[a][3];M[bb*4+a]=sum;}
for(a=0;a<3;a++)for(bb=0;bb<3;bb++)R[bb*3+a]=V[a][bb];
gl.uniformMatrix4fv(um,false,M);gl.uniformMatrix3fv(ur,false,R);gl.drawElements(gl.TRIANGLES,3*nt,gl.UNSIGNED_INT,0);}
function later(){if(!queued){queued=true;requestAnimationFrame(draw);}}
var pts={},pinch=0;
cv.addEventListener('pointerdown',function(ev){cv.setPointerCapture(ev.pointerId);pts[ev.pointerId]=[ev.clientX,ev.clientY];});
cv.addEventListener('pointermove',function(ev){var p=pts[ev.pointerId];if(!p)return;var ids=Object.keys(pts);
if(ids.length==1){az-=(ev.clientX-p[0])*0.01;el=Math.max(-1.5,Math.min(1.5,el+(ev.clientY-p[1])*0.01));}
pts[ev.pointerId]=[ev.clientX,ev.clientY];
if(ids.length==2){var g=pts[ids[0]],h=pts[ids[1]],dd=Math.hypot(g[0]-h[0],g[1]-h[1]);if(pinch)dist=Math.max(1.2,Math.min(12,dist*pinch/dd));pinch=dd;}later();});
function up(ev){delete pts[ev.pointerId];pinch=0;}
cv.addEventListener('pointerup',up);cv.addEventListener('pointercancel',up);
cv.addEventListener('wheel',function(ev){ev.preventDefault();dist=Math.max(1.2,Math.min(12,dist*Math.exp(ev.deltaY*0.001)));later();},{passive:false});
cv.addEventListener('dblclick',function(){az=A0;el=E0;dist=D0;later();});
window.addEventListener('resize',later);
cv.style.display='block';po.style.display='none';draw();
})();"#;

#[cfg(test)]
mod tests {
    use super::*;

    /// A latitude-longitude sphere of radius 1 with `n` rings and `2 n` segments.
    fn sphere(n: usize) -> Mesh {
        let mut positions = Vec::new();
        for i in 0..=n {
            let th = std::f64::consts::PI * i as f64 / n as f64;
            for j in 0..2 * n {
                let ph = std::f64::consts::PI * j as f64 / n as f64;
                positions.push([th.sin() * ph.cos(), th.sin() * ph.sin(), th.cos()]);
            }
        }
        let at = |i: usize, j: usize| (i * 2 * n + j % (2 * n)) as u32;
        let mut triangles = Vec::new();
        for i in 0..n {
            for j in 0..2 * n {
                triangles.push([at(i, j), at(i + 1, j), at(i + 1, j + 1)]);
                triangles.push([at(i, j), at(i + 1, j + 1), at(i, j + 1)]);
            }
        }
        Mesh { positions, normals: Vec::new(), triangles }
    }

    #[test]
    fn decimation_fits_the_budget_and_keeps_the_shape() {
        let m = sphere(200); // 160 000 triangles
        let d = decimate(&m, 40_000);
        assert!(d.triangles.len() <= 40_000 && d.triangles.len() > 10_000, "{}", d.triangles.len());
        // Cluster means lie inside the sphere by at most the sagitta of a cell: cells of
        // 2 / cells_along_axis; a radius error under 2 % holds for any grid finer than 20.
        for p in &d.positions {
            let r = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
            assert!((0.98..=1.0 + 1e-9).contains(&r), "radius {r}");
        }
        assert!(d.triangles.iter().flatten().all(|&i| (i as usize) < d.positions.len()));
        // A small mesh goes through as it is.
        let s = sphere(10);
        assert_eq!(decimate(&s, 40_000), s);
    }

    #[test]
    fn encoding_holds_quantised_positions_then_indices() {
        let m = Mesh {
            positions: vec![[0.0, 0.0, 0.0], [0.2, 0.0, 0.0], [0.0, 0.1, 0.05]],
            normals: vec![],
            triangles: vec![[0, 1, 2]],
        };
        let (b64, lo, extent) = encode(&m);
        assert_eq!((lo, extent), ([0.0; 3], 0.2));
        // 9 u16 = 18 bytes, padded to 20, then 3 u32: 32 bytes, 44 base64 characters.
        assert_eq!(b64.len(), 44);
        let h = html(&m, "data:image/png;base64,", "test");
        assert!(h.contains(r#"data-vertices="3" data-triangles="1""#));
    }
}
