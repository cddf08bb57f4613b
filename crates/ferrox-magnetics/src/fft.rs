//! FFT convolution of a lattice of identical cuboid cells with the cuboid demagnetizing
//! kernel: the interaction `h_i = sum_j N(x_i - x_j) m_j` of an `nx x ny x nz` lattice is a
//! discrete convolution (translation invariance), evaluated in O(N log N) by zero-padding to
//! `2nx x 2ny x 2nz` and multiplying spectra (as in mumax3 and OOMMF). The kernel spectrum is
//! computed once per lattice geometry and kept for the next operator of the same geometry
//! (up to [`KERNEL_CACHE_BYTES`] of the most recent ones).
//!
//! The 3-D real transform is composed here from the 1-D plans of `realfft` (x, real to
//! complex) and `rustfft` (y and z, complex), because neither crate offers a multi-dimensional
//! transform; lines are transformed in parallel with rayon.

use crate::elements::Lattice;
use crate::kernels::cuboid;
use rayon::prelude::*;
use realfft::{ComplexToReal, RealFftPlanner, RealToComplex};
use rustfft::num_complex::Complex64;
use rustfft::{Fft, FftPlanner};
use std::sync::Arc;

/// A forward/backward 3-D real FFT pair of fixed padded size.
struct Fft3 {
    p: [usize; 3],
    cx: usize,
    r2c: Arc<dyn RealToComplex<f64>>,
    c2r: Arc<dyn ComplexToReal<f64>>,
    fy: Arc<dyn Fft<f64>>,
    iy: Arc<dyn Fft<f64>>,
    fz: Arc<dyn Fft<f64>>,
    iz: Arc<dyn Fft<f64>>,
}

impl Fft3 {
    fn new(p: [usize; 3]) -> Self {
        let mut rp = RealFftPlanner::<f64>::new();
        let mut cp = FftPlanner::<f64>::new();
        Fft3 {
            p,
            cx: p[0] / 2 + 1,
            r2c: rp.plan_fft_forward(p[0]),
            c2r: rp.plan_fft_inverse(p[0]),
            fy: cp.plan_fft_forward(p[1]),
            iy: cp.plan_fft_inverse(p[1]),
            fz: cp.plan_fft_forward(p[2]),
            iz: cp.plan_fft_inverse(p[2]),
        }
    }

    fn spectrum_len(&self) -> usize {
        self.cx * self.p[1] * self.p[2]
    }

    /// Transforms along y then z (or z then y for `inverse`) in place, on a complex array of
    /// shape (cx, py, pz), x fastest. Only the z-planes below `nz_live` can be nonzero before
    /// a forward transform, and only those are needed after an inverse one (zero padding):
    /// the y pass skips the others.
    fn yz(&self, data: &mut [Complex64], inverse: bool, nz_live: usize) {
        let [_, py, pz] = self.p;
        let cx = self.cx;
        let (fy, fz) = if inverse { (&self.iy, &self.iz) } else { (&self.fy, &self.fz) };
        let along_y = |data: &mut [Complex64]| {
            // each z-plane is contiguous (cx * py); lines along y have stride cx
            data.par_chunks_mut(cx * py).take(nz_live).for_each(|plane| {
                let mut line = vec![Complex64::new(0.0, 0.0); py];
                let mut scratch = vec![Complex64::new(0.0, 0.0); fy.get_inplace_scratch_len()];
                for kx in 0..cx {
                    for iy in 0..py {
                        line[iy] = plane[kx + cx * iy];
                    }
                    fy.process_with_scratch(&mut line, &mut scratch);
                    for iy in 0..py {
                        plane[kx + cx * iy] = line[iy];
                    }
                }
            });
        };
        let along_z = |data: &mut [Complex64]| {
            // lines along z have stride cx * py: blocks of BLOCK neighbouring columns are
            // gathered into contiguous lines, transformed and put back, blocks in parallel
            const BLOCK: usize = 16;
            let stride = cx * py;
            let ptr = SharedMut(data.as_mut_ptr());
            (0..stride.div_ceil(BLOCK)).into_par_iter().for_each_init(
                || (vec![Complex64::new(0.0, 0.0); BLOCK * pz], vec![Complex64::new(0.0, 0.0); fz.get_inplace_scratch_len()]),
                |(buf, scratch), b| {
                    let c0 = b * BLOCK;
                    let w = BLOCK.min(stride - c0);
                    let base = ptr.get();
                    // SAFETY: block b reads and writes only the columns c0..c0 + w of every
                    // z-plane, disjoint from every other block's; `data` outlives the loop.
                    unsafe {
                        for iz in 0..pz {
                            for k in 0..w {
                                buf[k * pz + iz] = *base.add(c0 + k + stride * iz);
                            }
                        }
                        for k in 0..w {
                            fz.process_with_scratch(&mut buf[k * pz..(k + 1) * pz], scratch);
                        }
                        for iz in 0..pz {
                            for k in 0..w {
                                *base.add(c0 + k + stride * iz) = buf[k * pz + iz];
                            }
                        }
                    }
                },
            );
        };
        if inverse {
            along_z(data);
            along_y(data);
        } else {
            along_y(data);
            along_z(data);
        }
    }

    /// Real (px, py, pz) -> complex (cx, py, pz). Only `live` = (ny, nz) leading rows and planes
    /// of the input may be nonzero (the rest is zero padding): the x pass skips the others.
    fn forward(&self, real: &mut [f64], out: &mut [Complex64], live: [usize; 2]) {
        let [px, py, _] = self.p;
        let cx = self.cx;
        real.par_chunks_mut(px).zip(out.par_chunks_mut(cx)).enumerate().for_each(|(line, (r, c))| {
            let (iy, iz) = (line % py, line / py);
            if iy < live[0] && iz < live[1] {
                let mut scratch = self.r2c.make_scratch_vec();
                self.r2c.process_with_scratch(r, c, &mut scratch).expect("r2c length");
            } else {
                c.iter_mut().for_each(|v| *v = Complex64::new(0.0, 0.0));
            }
        });
        self.yz(out, false, live[1]);
    }

    /// Complex (cx, py, pz) -> real (px, py, pz), unnormalized (times px py pz). Only the
    /// `live` = (ny, nz) leading rows and planes of the output are computed (the rest is left
    /// as it was): a convolution's result is read there only.
    fn inverse(&self, spec: &mut [Complex64], real: &mut [f64], live: [usize; 2]) {
        let [px, py, _] = self.p;
        let cx = self.cx;
        self.yz(spec, true, live[1]);
        spec.par_chunks_mut(cx).zip(real.par_chunks_mut(px)).enumerate().for_each(|(line, (c, r))| {
            let (iy, iz) = (line % py, line / py);
            if !(iy < live[0] && iz < live[1]) {
                return;
            }
            // the DC and Nyquist bins of a real signal's spectrum have zero imaginary parts;
            // rounding leaves ~1e-17 there, which realfft rejects, so clear it
            c[0].im = 0.0;
            if px % 2 == 0 {
                c[cx - 1].im = 0.0;
            }
            let mut scratch = self.c2r.make_scratch_vec();
            self.c2r.process_with_scratch(c, r, &mut scratch).expect("c2r length");
        });
    }
}

impl Fft3 {
    /// The spectra of the K components of a kernel table given at every padded grid index,
    /// pre-scaled by the inverse transform's 1 / (px py pz).
    fn table_spectra<const K: usize>(&self, table: &[[f64; K]]) -> Vec<Vec<Complex64>> {
        let scale = 1.0 / table.len() as f64;
        (0..K)
            .map(|c| {
                let mut real: Vec<f64> = table.iter().map(|t| t[c] * scale).collect();
                let mut spec = vec![Complex64::new(0.0, 0.0); self.spectrum_len()];
                self.forward(&mut real, &mut spec, [self.p[1], self.p[2]]);
                spec
            })
            .collect()
    }

    /// Three real fields on the (px, py, pz) grid (component `c` written by `fill(c, grid)` into
    /// a zeroed grid, nonzero only in the `live` = (ny, nz) leading rows and planes), each
    /// transformed, multiplied at every frequency `f` by the symmetric 3x3 `k(f)` =
    /// `[xx, yy, zz, xy, xz, yz]`, and transformed back (unnormalized; read in `live` only).
    fn symmetric_product<T>(&self, fill: impl Fn(usize, &mut [f64]) + Sync, k: impl Fn(usize) -> [T; 6] + Sync, live: [usize; 2]) -> Vec<Vec<f64>>
    where
        T: Copy + std::ops::Mul<Complex64, Output = Complex64>,
    {
        let total = self.p[0] * self.p[1] * self.p[2];
        let slen = self.spectrum_len();
        let mut spec: Vec<Vec<Complex64>> = (0..3)
            .into_par_iter()
            .map(|c| {
                let mut real = vec![0.0f64; total];
                fill(c, &mut real);
                let mut s = vec![Complex64::new(0.0, 0.0); slen];
                self.forward(&mut real, &mut s, live);
                s
            })
            .collect();
        let (s0, rest) = spec.split_at_mut(1);
        let (s1, s2) = rest.split_at_mut(1);
        s0[0].par_iter_mut().zip(s1[0].par_iter_mut()).zip(s2[0].par_iter_mut()).enumerate().for_each(|(f, ((a, b), c))| {
            let k = k(f);
            let (x, y, z) = (*a, *b, *c);
            *a = k[0] * x + k[3] * y + k[4] * z;
            *b = k[3] * x + k[1] * y + k[5] * z;
            *c = k[4] * x + k[5] * y + k[2] * z;
        });
        spec.par_iter_mut()
            .map(|s| {
                let mut real = vec![0.0f64; total];
                self.inverse(s, &mut real, live);
                real
            })
            .collect()
    }
}

/// A raw pointer shared by rayon tasks that write disjoint parts of one buffer (the strided
/// z-lines above; no safe slice split expresses an interleaved partition).
#[derive(Clone, Copy)]
struct SharedMut(*mut Complex64);
unsafe impl Send for SharedMut {}
unsafe impl Sync for SharedMut {}
impl SharedMut {
    fn get(self) -> *mut Complex64 {
        self.0
    }
}

/// Kernel spectra of the 6 tensor components (xx, yy, zz, xy, xz, yz), pre-scaled by the
/// inverse transform's 1/(px py pz).
type KernelSpectra = Arc<Vec<Vec<Complex64>>>;

/// Lattice dimensions, cell spacing and cell half-sizes (as bits): what a kernel depends on.
type KernelKey = ([usize; 3], [u64; 3], [u64; 3]);

/// Kernel spectra and circulant inverses of the most recently used geometries are kept up to
/// this many bytes in all, so a geometry solved again (a time loop re-solving the same blocks
/// or voxel grid, a field sweep) skips the kernel's tensors (one cuboid tensor per padded
/// cell, ~1 s at 10^6 cells on 2 cores) and transforms. A larger one is used and not kept.
pub const KERNEL_CACHE_BYTES: usize = 256 << 20;

#[derive(Clone)]
enum Cached {
    Kernel(KernelSpectra),
    /// A circulant inverse's per-frequency matrices, for one `1/chi` (its bits in the key).
    Circulant(Arc<Vec<[f64; 6]>>),
}

impl Cached {
    fn bytes(&self) -> usize {
        match self {
            Cached::Kernel(k) => k.iter().map(|c| c.len() * std::mem::size_of::<Complex64>()).sum(),
            Cached::Circulant(c) => c.len() * 48,
        }
    }
}

/// Cache key: the cuboid kernel's geometry and, for a circulant inverse, `1/chi`'s bits; or
/// the cell lattice of a charge kernel ([`ChargeConvolution`], in units of the cell).
#[derive(Clone, Copy, PartialEq, Eq)]
enum CacheKey {
    Cuboid(KernelKey, Option<u64>),
    Charge([usize; 3]),
}

static KERNEL_CACHE: std::sync::Mutex<Vec<(CacheKey, Cached)>> = std::sync::Mutex::new(Vec::new());

/// The cached entry of `key`, moved to the front (most recent).
fn cache_get(key: &CacheKey) -> Option<Cached> {
    let mut c = KERNEL_CACHE.lock().unwrap_or_else(|e| e.into_inner());
    let i = c.iter().position(|(k, _)| k == key)?;
    let e = c.remove(i);
    let v = e.1.clone();
    c.insert(0, e);
    Some(v)
}

/// Keeps `v` as the most recent entry, evicting the least recent past the byte budget.
fn cache_put(key: CacheKey, v: Cached) {
    if v.bytes() > KERNEL_CACHE_BYTES {
        return;
    }
    let mut c = KERNEL_CACHE.lock().unwrap_or_else(|e| e.into_inner());
    c.retain(|(k, _)| *k != key);
    c.insert(0, (key, v));
    let mut total = 0;
    c.retain(|(_, s)| {
        total += s.bytes();
        total <= KERNEL_CACHE_BYTES
    });
}

/// The demagnetizing-field convolution of one lattice: `apply` maps cell magnetizations to
/// `sum_j N(x_i - x_j) m_j` (self term included).
pub struct LatticeConvolution {
    pub dims: [usize; 3],
    fft: Fft3,
    kernel: KernelSpectra,
}

impl LatticeConvolution {
    pub fn new(lat: &Lattice, half: [f64; 3]) -> Self {
        Self::with_circulant(lat, half, None).0
    }

    /// The convolution and, for `inv_chi = Some(1 / chi)`, the circulant preconditioner of
    /// the scaled equations `(1/chi + N) M = H` on this lattice (see [`CirculantInverse`]),
    /// both from one evaluation of the kernel table.
    pub fn with_circulant(lat: &Lattice, half: [f64; 3], inv_chi: Option<f64>) -> (Self, Option<CirculantInverse>) {
        let [nx, ny, nz] = lat.dims;
        let p = [2 * nx, 2 * ny, 2 * nz];
        let fft = Fft3::new(p);
        let key: KernelKey = (lat.dims, lat.spacing.map(f64::to_bits), half.map(f64::to_bits));
        if let Some(Cached::Kernel(kernel)) = cache_get(&CacheKey::Cuboid(key, None)) {
            let circ = match inv_chi {
                None => Some(None),
                Some(k) => match cache_get(&CacheKey::Cuboid(key, Some(k.to_bits()))) {
                    Some(Cached::Circulant(inv)) => Some(Some(CirculantInverse { dims: lat.dims, fft: Fft3::new(lat.dims), inv })),
                    _ => None,
                },
            };
            if let Some(circ) = circ {
                return (LatticeConvolution { dims: lat.dims, fft, kernel }, circ);
            }
        }
        let total = p[0] * p[1] * p[2];
        // kernel at every padded index: offset d in [-(n-1), n-1] stored at d mod p; the
        // offset +-n (index n) never occurs and stays 0
        let signed = |i: usize, n: usize, pd: usize| -> Option<f64> {
            if i < n {
                Some(i as f64)
            } else if i > pd - n {
                Some(i as f64 - pd as f64)
            } else {
                None
            }
        };
        let tensors: Vec<[f64; 6]> = (0..total)
            .into_par_iter()
            .map(|idx| {
                let ix = idx % p[0];
                let iy = (idx / p[0]) % p[1];
                let iz = idx / (p[0] * p[1]);
                match (signed(ix, nx, p[0]), signed(iy, ny, p[1]), signed(iz, nz, p[2])) {
                    (Some(dx), Some(dy), Some(dz)) => {
                        cuboid::demag_tensor([dx * lat.spacing[0], dy * lat.spacing[1], dz * lat.spacing[2]], half)
                    }
                    _ => [0.0; 6],
                }
            })
            .collect();
        let circulant = inv_chi.and_then(|k| CirculantInverse::new(lat.dims, p, &tensors, k));
        let kernel = Arc::new(fft.table_spectra(&tensors));
        cache_put(CacheKey::Cuboid(key, None), Cached::Kernel(kernel.clone()));
        if let (Some(k), Some(c)) = (inv_chi, &circulant) {
            cache_put(CacheKey::Cuboid(key, Some(k.to_bits())), Cached::Circulant(c.inv.clone()));
        }
        (LatticeConvolution { dims: lat.dims, fft, kernel }, circulant)
    }

    /// `h = N * m` for elements on the lattice, `m` and `h` as (elements, 3) rows: all cells
    /// in x-fastest order when `index` is `None`, else element `e` in cell `index[e]`
    /// (flat `ix + nx (iy + ny iz)`), the other cells empty.
    pub fn apply(&self, m: &[[f64; 3]], h: &mut [[f64; 3]], index: Option<&[usize]>) {
        let [nx, ny, nz] = self.dims;
        let p = self.fft.p;
        let fill = |c: usize, real: &mut [f64]| match index {
            None => {
                for iz in 0..nz {
                    for iy in 0..ny {
                        for ix in 0..nx {
                            real[ix + p[0] * (iy + p[1] * iz)] = m[ix + nx * (iy + ny * iz)][c];
                        }
                    }
                }
            }
            Some(idx) => {
                for (e, &f) in idx.iter().enumerate() {
                    let (ix, iy, iz) = (f % nx, (f / nx) % ny, f / (nx * ny));
                    real[ix + p[0] * (iy + p[1] * iz)] = m[e][c];
                }
            }
        };
        // H_a = sum_b K_ab M_b, per frequency
        let k = &self.kernel;
        let outs = self.fft.symmetric_product(fill, |f| [k[0][f], k[1][f], k[2][f], k[3][f], k[4][f], k[5][f]], [ny, nz]);
        match index {
            None => h.par_chunks_mut(nx).enumerate().for_each(|(row, hs)| {
                let iy = row % ny;
                let iz = row / ny;
                for (ix, hv) in hs.iter_mut().enumerate() {
                    let idx = ix + p[0] * (iy + p[1] * iz);
                    *hv = [outs[0][idx], outs[1][idx], outs[2][idx]];
                }
            }),
            Some(idx) => h.par_iter_mut().zip(idx.par_iter()).for_each(|(hv, &f)| {
                let (ix, iy, iz) = (f % nx, (f / nx) % ny, f / (nx * ny));
                let g = ix + p[0] * (iy + p[1] * iz);
                *hv = [outs[0][g], outs[1][g], outs[2][g]];
            }),
        }
    }
}

/// The Coulomb product `u_a = sum_b G_ab q_b` of the potential form
/// ([`crate::potential`]) over a lattice of `nx x ny x nz` unit cells: its elements are the
/// cells and the faces of the three orientations, four lattices in all (a face normal to d has
/// `n_d + 1` positions along d), and G between a kind `t` at `x` and a kind `s` at `y` depends on
/// `y - x` only, so the product is 16 discrete convolutions, done as one: four element grids
/// transformed, a 4 x 4 matrix per frequency, four transformed back. All four grids are zero
/// padded to at least `2 n_d + 1` (the next even size with no prime factor above 13, which
/// rustfft transforms by its butterflies; 82 = 2 x 41 took 1.7x the time of 84, 140 against
/// 130 = 2 x 5 x 13 was slower for its size), so the offsets `-n_d..=n_d` of every pair of kinds fit without wrapping. The kernel table (10 spectra: `G_ts(e) = G_st(-e)`, so the spectrum of (t, s) is the
/// complex conjugate of (s, t)'s) depends on the lattice's cell counts only (G is in units of
/// the cell) and is kept in the kernel cache as the cuboid kernel's is.
pub struct ChargeConvolution {
    dims: [usize; 3],
    fft: Fft3,
    /// Spectra of the pairs `t <= s` in [`charge_pair`]'s order, pre-scaled by `1 / (px py pz)`.
    kernel: KernelSpectra,
}

/// The smallest even number >= `m` with no prime factor above 13.
fn smooth_even(m: usize) -> usize {
    let mut p = m.max(2) + m % 2;
    loop {
        let mut r = p;
        for f in [2, 3, 5, 7, 11, 13] {
            while r % f == 0 {
                r /= f;
            }
        }
        if r == 1 {
            return p;
        }
        p += 2;
    }
}

/// Index of the kernel spectrum of kinds `t <= s` (kinds 0..4, [`crate::kernels::charge::Element::ALL`]).
#[inline]
fn charge_pair(t: usize, s: usize) -> usize {
    debug_assert!(t <= s && s < 4);
    // rows 0: 0..4 (4), 1: 1..4 (3), 2: 2..4 (2), 3: 3 (1)
    [0, 4, 7, 9][t] + s - t
}

impl ChargeConvolution {
    pub fn new(dims: [usize; 3]) -> Self {
        use crate::kernels::charge::{element_pair, Element};
        let p = dims.map(|n| smooth_even(2 * n + 1));
        let fft = Fft3::new(p);
        if let Some(Cached::Kernel(kernel)) = cache_get(&CacheKey::Charge(dims)) {
            return ChargeConvolution { dims, fft, kernel };
        }
        let total = p[0] * p[1] * p[2];
        // offset e in [-n, n] at e mod p; index n + 1 never occurs
        let signed = |i: usize, n: usize, pd: usize| -> Option<i64> {
            if i <= n {
                Some(i as i64)
            } else if i >= pd - n {
                Some(i as i64 - pd as i64)
            } else {
                None
            }
        };
        // the table of the convolution u_t(x) = sum_y K_ts(x - y) q_s(y): K_ts(e) =
        // G(t at x, s at y = x - e) = G_st(e) (source s taken as the target at the origin)
        let tables: Vec<[f64; 10]> = (0..total)
            .into_par_iter()
            .with_min_len(256)
            .map(|idx| {
                let (ix, iy, iz) = (idx % p[0], (idx / p[0]) % p[1], idx / (p[0] * p[1]));
                let mut out = [0.0; 10];
                if let (Some(ex), Some(ey), Some(ez)) = (signed(ix, dims[0], p[0]), signed(iy, dims[1], p[1]), signed(iz, dims[2], p[2])) {
                    for t in 0..4 {
                        for s in t..4 {
                            out[charge_pair(t, s)] = element_pair(Element::ALL[s], Element::ALL[t], [ex, ey, ez]);
                        }
                    }
                }
                out
            })
            .collect();
        let kernel = Arc::new(fft.table_spectra(&tables));
        cache_put(CacheKey::Charge(dims), Cached::Kernel(kernel.clone()));
        ChargeConvolution { dims, fft, kernel }
    }

    /// `u = G q` for elements of kinds and lattice positions `elements` (kind 0 a cell, 1 + d a
    /// face normal to d; positions within the kind's lattice), each at most once.
    pub fn apply(&self, elements: &[(usize, [i64; 3])], q: &[f64], u: &mut [f64]) {
        let p = self.fft.p;
        let total = p[0] * p[1] * p[2];
        let slen = self.fft.spectrum_len();
        let live = [self.dims[1] + 1, self.dims[2] + 1];
        let at = |pos: [i64; 3]| pos[0] as usize + p[0] * (pos[1] as usize + p[1] * pos[2] as usize);
        let mut spec: Vec<Vec<Complex64>> = (0..4)
            .into_par_iter()
            .map(|kind| {
                let mut real = vec![0.0f64; total];
                for (&(k, pos), &v) in elements.iter().zip(q) {
                    if k == kind {
                        real[at(pos)] = v;
                    }
                }
                let mut s = vec![Complex64::new(0.0, 0.0); slen];
                self.fft.forward(&mut real, &mut s, live);
                s
            })
            .collect();
        let k = &self.kernel;
        {
            let [s0, s1, s2, s3] = &mut spec[..] else { unreachable!() };
            s0.par_iter_mut().zip(s1.par_iter_mut()).zip(s2.par_iter_mut()).zip(s3.par_iter_mut()).enumerate().for_each(|(f, (((a, b), c), d))| {
                let x = [*a, *b, *c, *d];
                let mut y = [Complex64::new(0.0, 0.0); 4];
                for t in 0..4 {
                    for s in 0..4 {
                        let kts = if t <= s { k[charge_pair(t, s)][f] } else { k[charge_pair(s, t)][f].conj() };
                        y[t] += kts * x[s];
                    }
                }
                (*a, *b, *c, *d) = (y[0], y[1], y[2], y[3]);
            });
        }
        let reals: Vec<Vec<f64>> = spec
            .par_iter_mut()
            .map(|s| {
                let mut real = vec![0.0f64; total];
                self.fft.inverse(s, &mut real, live);
                real
            })
            .collect();
        u.par_iter_mut().zip(elements.par_iter()).for_each(|(o, &(k, pos))| *o = reals[k][at(pos)]);
    }
}

/// T. Chan's optimal circulant preconditioner (Chan 1988, SIAM J. Sci. Stat. Comput. 9; the
/// multilevel form of Chan & Olkin 1994) for the scaled interaction equations
/// `(1/chi + N) M = H` of one lattice with uniform chi: the block-Toeplitz operator `N` on the
/// `nx x ny x nz` lattice is replaced by the periodic (circulant) one whose kernel is
/// `c(j) = sum over the 8 wraps of prod_k w_k t(j - s n)`, `w_k = (n_k - j_k)/n_k` or
/// `j_k / n_k`, which the FFT of the lattice diagonalizes into one 3x3 matrix per frequency;
/// those are inverted once. The Toeplitz operator of an SPD kernel gives an SPD circulant, so
/// the preconditioner keeps CG applicable; it captures the lattice's response at every
/// wavelength (the spread block Jacobi leaves), not the body's surface. Cells missing from
/// the lattice (a set with holes) are zero in the transform.
pub struct CirculantInverse {
    dims: [usize; 3],
    fft: Fft3,
    /// Per frequency of the half spectrum: the inverse of `1/chi + C(k)`, `[xx, yy, zz, xy,
    /// xz, yz]`, pre-scaled by the inverse transform's `1 / (nx ny nz)`.
    inv: Arc<Vec<[f64; 6]>>,
}

impl CirculantInverse {
    /// `padded` and `tensors`: the convolution's kernel table (offset `d` at `d mod padded`).
    /// `None` when some frequency's matrix is not positive definite.
    fn new(dims: [usize; 3], padded: [usize; 3], tensors: &[[f64; 6]], inv_chi: f64) -> Option<Self> {
        let [nx, ny, nz] = dims;
        let total = nx * ny * nz;
        let at = |d: [i64; 3]| -> [f64; 6] {
            let ix = d[0].rem_euclid(padded[0] as i64) as usize;
            let iy = d[1].rem_euclid(padded[1] as i64) as usize;
            let iz = d[2].rem_euclid(padded[2] as i64) as usize;
            tensors[ix + padded[0] * (iy + padded[1] * iz)]
        };
        let c: Vec<[f64; 6]> = (0..total)
            .into_par_iter()
            .map(|idx| {
                let j = [idx % nx, (idx / nx) % ny, idx / (nx * ny)];
                let mut acc = [0.0f64; 6];
                for wrap in 0..8usize {
                    let mut w = 1.0;
                    let mut d = [0i64; 3];
                    for k in 0..3 {
                        let n = dims[k] as f64;
                        if wrap >> k & 1 == 0 {
                            w *= (n - j[k] as f64) / n;
                            d[k] = j[k] as i64;
                        } else {
                            w *= j[k] as f64 / n;
                            d[k] = j[k] as i64 - dims[k] as i64;
                        }
                    }
                    if w != 0.0 {
                        let t = at(d);
                        for q in 0..6 {
                            acc[q] += w * t[q];
                        }
                    }
                }
                acc
            })
            .collect();
        let fft = Fft3::new(dims);
        let spec: Vec<Vec<Complex64>> = (0..6)
            .into_par_iter()
            .map(|q| {
                let mut real: Vec<f64> = c.iter().map(|t| t[q]).collect();
                let mut sp = vec![Complex64::new(0.0, 0.0); fft.spectrum_len()];
                fft.forward(&mut real, &mut sp, [ny, nz]);
                sp
            })
            .collect();
        let scale = 1.0 / total as f64;
        let inv: Option<Vec<[f64; 6]>> = (0..fft.spectrum_len())
            .into_par_iter()
            .map(|f| {
                // the kernel is even, so the symbol is real
                let m = [
                    [inv_chi + spec[0][f].re, spec[3][f].re, spec[4][f].re],
                    [spec[3][f].re, inv_chi + spec[1][f].re, spec[5][f].re],
                    [spec[4][f].re, spec[5][f].re, inv_chi + spec[2][f].re],
                ];
                // positive definite: leading minors > 0
                let d1 = m[0][0];
                let d2 = m[0][0] * m[1][1] - m[0][1] * m[1][0];
                let d3 = m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1]) - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
                    + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0]);
                if !(d1 > 0.0 && d2 > 0.0 && d3 > 0.0) {
                    return None;
                }
                let i = ferrox_core::vec3::inverse(&m)?;
                Some([i[0][0] * scale, i[1][1] * scale, i[2][2] * scale, i[0][1] * scale, i[0][2] * scale, i[1][2] * scale])
            })
            .collect();
        Some(CirculantInverse { dims, fft, inv: Arc::new(inv?) })
    }

    /// `z = P^-1 r` for elements on the lattice (rows as in [`LatticeConvolution::apply`]).
    pub fn apply(&self, r: &[[f64; 3]], z: &mut [[f64; 3]], index: Option<&[usize]>) {
        let [_, ny, nz] = self.dims;
        let fill = |c: usize, real: &mut [f64]| match index {
            None => real.iter_mut().zip(r).for_each(|(v, ri)| *v = ri[c]),
            Some(idx) => idx.iter().zip(r).for_each(|(&f, ri)| real[f] = ri[c]),
        };
        let outs = self.fft.symmetric_product(fill, |f| self.inv[f], [ny, nz]);
        match index {
            None => z.par_iter_mut().enumerate().for_each(|(e, zi)| *zi = [outs[0][e], outs[1][e], outs[2][e]]),
            Some(idx) => z.par_iter_mut().zip(idx.par_iter()).for_each(|(zi, &f)| *zi = [outs[0][f], outs[1][f], outs[2][f]]),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn smooth_sizes_are_even_and_13_smooth() {
        assert_eq!([3, 9, 41, 61, 81, 101, 129, 201].map(smooth_even), [4, 10, 42, 64, 84, 104, 130, 208]);
    }

    #[test]
    fn kernels_are_kept_by_geometry() {
        // a second convolution of the same geometry shares the first one's kernel spectra (no
        // tensors, no transforms) and gives the same product; another spacing does not
        let lat = Lattice { origin: [0.0; 3], spacing: [1e-3, 1e-3, 0.5e-3], dims: [5, 4, 3] };
        let half = [0.5e-3, 0.5e-3, 0.25e-3];
        let a = LatticeConvolution::new(&lat, half);
        let b = LatticeConvolution::new(&lat, half);
        assert!(Arc::ptr_eq(&a.kernel, &b.kernel));
        // a circulant for one chi is kept too; another chi builds its own
        let (_, c1) = LatticeConvolution::with_circulant(&lat, half, Some(0.01));
        let (_, c2) = LatticeConvolution::with_circulant(&lat, half, Some(0.01));
        let (_, c3) = LatticeConvolution::with_circulant(&lat, half, Some(0.02));
        let (c1, c2, c3) = (c1.unwrap(), c2.unwrap(), c3.unwrap());
        assert!(Arc::ptr_eq(&c1.inv, &c2.inv) && !Arc::ptr_eq(&c1.inv, &c3.inv));
        let other = Lattice { spacing: [1e-3, 1e-3, 0.6e-3], ..lat };
        let c = LatticeConvolution::new(&other, [0.5e-3, 0.5e-3, 0.3e-3]);
        assert!(!Arc::ptr_eq(&a.kernel, &c.kernel));
        let m: Vec<[f64; 3]> = (0..60).map(|i| [(i % 7) as f64, 1.0, (i % 3) as f64]).collect();
        let (mut ha, mut hb) = (vec![[0.0; 3]; 60], vec![[0.0; 3]; 60]);
        a.apply(&m, &mut ha, None);
        b.apply(&m, &mut hb, None);
        assert_eq!(ha, hb);
        // against the direct sum
        let idx = |i: usize| [(i % 5) as f64, ((i / 5) % 4) as f64, (i / 20) as f64];
        for i in [0usize, 17, 59] {
            let mut h = [0.0; 3];
            for (j, mj) in m.iter().enumerate() {
                let (pi, pj) = (idx(i), idx(j));
                let t = cuboid::demag_tensor(std::array::from_fn(|d| (pi[d] - pj[d]) * lat.spacing[d]), half);
                h[0] += t[0] * mj[0] + t[3] * mj[1] + t[4] * mj[2];
                h[1] += t[3] * mj[0] + t[1] * mj[1] + t[5] * mj[2];
                h[2] += t[4] * mj[0] + t[5] * mj[1] + t[2] * mj[2];
            }
            for d in 0..3 {
                assert!((h[d] - ha[i][d]).abs() < 1e-12 * (1.0 + h[d].abs()), "{i} {d}: {} vs {}", h[d], ha[i][d]);
            }
        }
    }
}
