//! Grouping (thesis Sec. 2.2.4): particles are binned into voxels, each voxel with enough
//! particles becomes one cuboid element, the voxel system is solved, and the voxel
//! magnetizations are interpolated back to the particles by a quadratic least-squares fit
//! over the voxel and its 26 neighbours (eqs. 2.61-2.64), constant where fewer than 10
//! neighbours hold particles.
//!
//! Partly filled voxels (decision, the thesis is silent): a voxel's element is the bounding
//! box of its particles' cells (the whole voxel when they fill it), with the particles'
//! volume-weighted susceptibility times the box's fill fraction
//! `phi = (sum of particle volumes) / box volume` (capped at 1). A free surface cutting a
//! voxel thus keeps its place and the material its density; a voxel-sized element with a
//! diluted susceptibility instead (the plain volume-fraction rule) would spread the material
//! over the whole voxel, which for a half-full surface layer in a normal field overstates its
//! magnetization by (1 + chi) / (1 + chi/2) (20% at chi = 0.5; tested). A voxel of spheres
//! (which fill at most 0.52 of a box of their cells even when they touch) takes the
//! Maxwell-Garnett susceptibility `3 phi chi / (3 + (1 - phi) chi)` instead: the mean
//! magnetization of spheres of chi at volume fraction phi, each polarized by its own shape.
//! The fit and the particle values use the material magnetization `M_element / phi`. Full voxels form a
//! lattice (FFT path); the partial ones are a second set.
//!
//! Particles in dropped voxels (fewer than `min_particles`) take the material magnetization
//! of their nearest kept neighbour voxel, or, with none, that of a lone particle in the
//! source field, `chi H / (1 + chi N_self)`.
//!
//! Lattice bodies (blocks) are not grouped: they are solved together with the voxels.

use crate::elements::{Elements, Shape};
use crate::system::{MagneticSystem, SolveOptions, SolveReport};
use ferrox_core::error::{FerroxError, Result};
use ferrox_core::lsq::{eval_linear, eval_quadratic, fit_linear, fit_quadratic};
use ferrox_core::vec3::Vec3;
use rayon::prelude::*;
use std::collections::HashMap;

/// A voxel's element box snaps to a voxel face its particles' cells come within this fraction
/// of the voxel edge of. Below one particle layer for the voxels in use (0.25 of a voxel of
/// four particles), so a voxel missing a whole layer of particles keeps its box.
pub const SNAP_FRACTION: f64 = 0.2;

#[derive(Debug, Clone, Copy)]
pub struct GroupingOptions {
    /// Voxel edge length [m].
    pub voxel: f64,
    /// Voxels with fewer particles are dropped (binning only).
    pub min_particles: usize,
    /// How particles fill the voxels.
    pub fill: GroupingFill,
}

/// How grouping assigns particles to voxels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum GroupingFill {
    /// Each particle in the voxel holding its centre (the thesis's grouping, this module).
    #[default]
    Bin,
    /// Trilinear spread onto a fixed voxel lattice, continuous in the particle positions
    /// ([`crate::smooth_grouping`]).
    Smooth,
}

#[derive(Debug, Clone, Default)]
pub struct GroupingReport {
    pub voxels: usize,
    pub dropped_voxels: usize,
    pub particles_in_dropped_voxels: usize,
    /// Voxels whose interpolation fell back to a linear fit (the quadratic one undetermined
    /// or overshooting).
    pub linear_voxels: usize,
    /// Voxels whose interpolation fell back to a constant (no usable linear fit either).
    pub constant_voxels: usize,
}

/// Elements of the system that grouping applies to: those of bodies not built as blocks.
fn groupable(el: &Elements) -> Vec<bool> {
    let mut g = vec![false; el.len()];
    for b in &el.bodies {
        let is_block = b.lattice.is_some() && b.lattice_index.is_none();
        if !is_block {
            g[b.start..b.end].iter_mut().for_each(|v| *v = true);
        }
    }
    g
}

/// How one kept voxel interpolates the material magnetization (in voxel units relative to its
/// element's centre).
#[derive(Debug, Clone)]
enum VoxelFit {
    Quadratic([[f64; 10]; 3]),
    Linear([[f64; 4]; 3]),
    Constant(Vec3),
}

/// The grouped solution as a field of position: the kept voxels' fits of the material
/// magnetization, evaluated where a particle is now. Between magnetic solves a moving fluid
/// takes its magnetization from here (the field stays where the solve put it, while the
/// particles move through it) instead of carrying each particle's value along.
#[derive(Debug, Clone, Default)]
pub struct GroupedField {
    lo: Vec3,
    h: f64,
    index: HashMap<[i64; 3], usize>,
    centre: Vec<Vec3>,
    fit: Vec<VoxelFit>,
    mat: Vec<Vec3>,
    /// Per voxel and component, the range a fitted value must stay in (the samples' range
    /// widened as in the solve); outside it the voxel's constant is used.
    range: Vec<(Vec3, Vec3)>,
    /// Set by the smooth fill: then the field is this one.
    smooth: Option<crate::smooth_grouping::SmoothField>,
}

impl GroupedField {
    fn key(&self, p: Vec3) -> [i64; 3] {
        let h = self.h;
        [((p[0] - self.lo[0]) / h).floor() as i64, ((p[1] - self.lo[1]) / h).floor() as i64, ((p[2] - self.lo[2]) / h).floor() as i64]
    }

    fn eval(&self, v: usize, p: Vec3) -> Vec3 {
        let (c, h) = (self.centre[v], self.h);
        let r = [(p[0] - c[0]) / h, (p[1] - c[1]) / h, (p[2] - c[2]) / h];
        match &self.fit[v] {
            VoxelFit::Quadratic(coef) => eval_quadratic(coef, r),
            VoxelFit::Linear(coef) => eval_linear(coef, r),
            VoxelFit::Constant(m) => *m,
        }
    }

    /// Material magnetization [A/m] at `p`: the fit of the kept voxel holding `p` (its
    /// constant where the fit leaves the sampled range), else the constant of the nearest
    /// kept voxel among its 26 neighbours; None with no kept voxel that near.
    pub fn at(&self, p: Vec3) -> Option<Vec3> {
        if let Some(s) = &self.smooth {
            return s.at(p);
        }
        let k = self.key(p);
        if let Some(&v) = self.index.get(&k) {
            let m = self.eval(v, p);
            let (lo, hi) = self.range[v];
            let inside = (0..3).all(|d| m[d] >= lo[d] && m[d] <= hi[d]);
            return Some(if inside { m } else { self.mat[v] });
        }
        let mut best: Option<(i64, usize)> = None;
        for dz in -1..=1i64 {
            for dy in -1..=1i64 {
                for dx in -1..=1i64 {
                    if let Some(&u) = self.index.get(&[k[0] + dx, k[1] + dy, k[2] + dz]) {
                        let d = dx * dx + dy * dy + dz * dz;
                        if best.is_none_or(|(bd, _)| d < bd) {
                            best = Some((d, u));
                        }
                    }
                }
            }
        }
        best.map(|(_, u)| self.mat[u])
    }
}

impl MagneticSystem {
    /// Solves with grouping; returns the magnetization of every element of this system.
    pub fn solve_grouped(&self, opts: &SolveOptions, gopts: &GroupingOptions) -> Result<(Vec<Vec3>, SolveReport, GroupingReport)> {
        self.solve_grouped_field(opts, gopts).map(|(m, rep, g, _)| (m, rep, g))
    }

    /// [`Self::solve_grouped`], with the solution also as a [`GroupedField`] of position.
    pub fn solve_grouped_field(&self, opts: &SolveOptions, gopts: &GroupingOptions) -> Result<(Vec<Vec3>, SolveReport, GroupingReport, GroupedField)> {
        self.validate()?;
        if !(gopts.voxel.is_finite() && gopts.voxel > 0.0) {
            return Err(FerroxError::invalid("voxel", gopts.voxel, "finite and > 0 (metres)"));
        }
        if gopts.min_particles < 1 {
            return Err(FerroxError::invalid("min_particles", gopts.min_particles, ">= 1"));
        }
        if gopts.fill == GroupingFill::Smooth {
            let (m, report, voxels, smooth) = self.solve_smooth_grouped(opts, gopts.voxel)?;
            let rep = GroupingReport { voxels, ..Default::default() };
            return Ok((m, report, rep, GroupedField { h: gopts.voxel, smooth: Some(smooth), ..Default::default() }));
        }
        let el = &self.elements;
        let grp = groupable(el);
        let parts: Vec<usize> = (0..el.len()).filter(|&i| grp[i]).collect();
        if parts.is_empty() {
            return Err(FerroxError::invalid("method", "'grouped'", "a system with particle sets (ElementSet) to group"));
        }
        let h = gopts.voxel;
        // voxel faces start at the particles' lowest cell faces, so a voxel of k particle
        // sizes holds whole particles (a grid through particle centres would shift every
        // voxel by half a particle from the particles it holds)
        let mut lo = [f64::INFINITY; 3];
        for &i in &parts {
            for d in 0..3 {
                lo[d] = lo[d].min(el.centers[i][d] - el.half[i][d]);
            }
        }
        let key = |p: Vec3| -> [i64; 3] { [((p[0] - lo[0]) / h).floor() as i64, ((p[1] - lo[1]) / h).floor() as i64, ((p[2] - lo[2]) / h).floor() as i64] };
        // the particles binned by voxel: (voxel, particle) pairs sorted in parallel (each pair
        // unique, so the order is fixed), the voxels in sorted order and each one's members in
        // increasing index order, as pushing them one by one would list them
        let mut keyed: Vec<([i64; 3], usize)> = parts.par_iter().map(|&i| (key(el.centers[i]), i)).collect();
        keyed.par_sort_unstable();
        let mut keys: Vec<[i64; 3]> = Vec::new();
        let mut starts: Vec<usize> = Vec::new();
        for (n, (k, _)) in keyed.iter().enumerate() {
            if keys.last() != Some(k) {
                keys.push(*k);
                starts.push(n);
            }
        }
        starts.push(keyed.len());
        let order: Vec<usize> = keyed.iter().map(|p| p.1).collect();
        let members_of = |kv: usize| &order[starts[kv]..starts[kv + 1]];
        let mut kept: Vec<[i64; 3]> = Vec::new();
        let mut kept_kv: Vec<usize> = Vec::new();
        let mut phi = Vec::new();
        let mut chi = Vec::new();
        let mut boxes: Vec<(Vec3, Vec3)> = Vec::new(); // (centre, size) of each kept voxel's element
        let mut full_flag: Vec<bool> = Vec::new();
        let mut rep = GroupingReport::default();
        for (kv, k) in keys.iter().enumerate() {
            let members = members_of(kv);
            if members.len() < gopts.min_particles {
                rep.dropped_voxels += 1;
                rep.particles_in_dropped_voxels += members.len();
                continue;
            }
            let vol: f64 = members.iter().map(|&i| el.volume(i)).sum();
            let chi_mean = members.iter().map(|&i| el.volume(i) * el.chi[i]).sum::<f64>() / vol;
            // bounding box of the members' cells, clipped to the voxel
            let vlo = [lo[0] + k[0] as f64 * h, lo[1] + k[1] as f64 * h, lo[2] + k[2] as f64 * h];
            let (mut bl, mut bh) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
            for &i in members {
                for d in 0..3 {
                    bl[d] = bl[d].min(el.centers[i][d] - el.half[i][d]).max(vlo[d]);
                    bh[d] = bh[d].max(el.centers[i][d] + el.half[i][d]).min(vlo[d] + h);
                }
            }
            // snap to the full voxel when within SNAP_FRACTION of it, so that voxels of
            // particles that have moved a little stay full (a lattice: FFT path) with their
            // fill fraction below 1, and only voxels missing whole particle layers are boxes
            for d in 0..3 {
                if (bl[d] - vlo[d]).abs() <= SNAP_FRACTION * h {
                    bl[d] = vlo[d];
                }
                if (bh[d] - vlo[d] - h).abs() <= SNAP_FRACTION * h {
                    bh[d] = vlo[d] + h;
                }
            }
            let is_full = (0..3).all(|d| bl[d] == vlo[d] && bh[d] == vlo[d] + h);
            // a full voxel's size is exactly h (bh - bl may differ from h in the last bit,
            // which would take it off the lattice)
            let size = if is_full { [h; 3] } else { [bh[0] - bl[0], bh[1] - bl[1], bh[2] - bl[2]] };
            let vbox = size[0] * size[1] * size[2];
            let f = (vol / vbox).min(1.0);
            kept.push(*k);
            kept_kv.push(kv);
            phi.push(f);
            // spheres do not fill space: their voxel is a Maxwell-Garnett medium (spheres of
            // chi at volume fraction f in vacuum), which is f chi to first order in chi but
            // stays bounded as chi grows (3 f / (1 - f) for chi -> infinity), where f chi
            // overstated a chi 999 packing's mean M by 2.2x (docs/validation.md)
            let spheres = members.iter().all(|&i| el.shape[i] == Shape::Sphere);
            chi.push(if spheres { 3.0 * f * chi_mean / (3.0 + (1.0 - f) * chi_mean) } else { f * chi_mean });
            let centre = if is_full { [vlo[0] + h / 2.0, vlo[1] + h / 2.0, vlo[2] + h / 2.0] } else { [(bl[0] + bh[0]) / 2.0, (bl[1] + bh[1]) / 2.0, (bl[2] + bh[2]) / 2.0] };
            boxes.push((centre, size));
            full_flag.push(is_full);
        }
        rep.voxels = kept.len();
        if kept.is_empty() {
            return Err(FerroxError::invalid(
                "min_particles",
                gopts.min_particles,
                format!("at most the fullest voxel's particle count: every voxel of {} m holds fewer particles, so all were dropped", h),
            ));
        }
        // the coarse system: the sources, the blocks as they are, the voxels as one set
        let mut coarse = Elements::default();
        let mut block_map: Vec<(usize, usize)> = Vec::new(); // (coarse start, original start) per block
        for b in &el.bodies {
            if b.lattice.is_some() && b.lattice_index.is_none() {
                let start = coarse.len();
                for i in b.start..b.end {
                    coarse.centers.push(el.centers[i]);
                    coarse.half.push(el.half[i]);
                    coarse.shape.push(el.shape[i]);
                    coarse.chi.push(el.chi[i]);
                    coarse.body_of.push(coarse.bodies.len());
                }
                let mut nb = b.clone();
                nb.start = start;
                nb.end = coarse.len();
                coarse.bodies.push(nb);
                block_map.push((start, b.start));
            }
        }
        // full voxels (a lattice: FFT path) and partial ones as two sets; `slot[v]` is the
        // coarse element of kept voxel v
        let full: Vec<usize> = (0..kept.len()).filter(|&v| full_flag[v]).collect();
        let partial: Vec<usize> = (0..kept.len()).filter(|&v| !full_flag[v]).collect();
        let mut slot = vec![0usize; kept.len()];
        for (name, group) in [("voxels", &full), ("partial voxels", &partial)] {
            if group.is_empty() {
                continue;
            }
            let start = coarse.len();
            let centers: Vec<Vec3> = group.iter().map(|&v| boxes[v].0).collect();
            let sizes: Vec<Vec3> = group.iter().map(|&v| boxes[v].1).collect();
            let chis: Vec<f64> = group.iter().map(|&v| chi[v]).collect();
            coarse.add_set(name, &centers, &sizes, &chis, Shape::Cuboid)?;
            for (j, &v) in group.iter().enumerate() {
                slot[v] = start + j;
            }
        }
        // voxels may overlap blocks or magnets that particles only touched: the overlap check
        // of the coarse system is skipped on purpose (validate ran on the particles)
        let sys = MagneticSystem { sources: self.sources.clone(), elements: coarse };
        let sol = if sys.elements.is_empty() {
            crate::system::Solution::from_magnetization(&sys, vec![])
        } else {
            sys.solve_unchecked(opts)?
        };
        let mut m = vec![[0.0; 3]; el.len()];
        for b in &el.bodies {
            if let Some(&(cs, os)) = block_map.iter().find(|(_, os)| *os == b.start) {
                for i in b.start..b.end {
                    m[i] = sol.m[cs + (i - os)];
                }
            }
        }
        // material magnetization of each kept voxel
        let index: HashMap<[i64; 3], usize> = kept.iter().enumerate().map(|(v, k)| (*k, v)).collect();
        let mut fits: Vec<VoxelFit> = Vec::with_capacity(kept.len());
        let mut ranges: Vec<(Vec3, Vec3)> = Vec::with_capacity(kept.len());
        let mat: Vec<Vec3> = (0..kept.len())
            .map(|v| {
                let mv = sol.m[slot[v]];
                [mv[0] / phi[v], mv[1] / phi[v], mv[2] / phi[v]]
            })
            .collect();
        // each voxel's fit from its neighbours' values, in parallel (each reads the solution and
        // writes only its own result), then put in place in voxel order
        enum Kind {
            Quadratic,
            Linear,
            Constant,
        }
        let fitted: Vec<(VoxelFit, (Vec3, Vec3), Vec<Vec3>, Kind)> = kept
            .par_iter()
            .enumerate()
            .with_min_len(16)
            .map(|(v, k)| {
                // samples at the element centres, in voxel units relative to this voxel's element
                let c = boxes[v].0;
                let mut pts = Vec::with_capacity(27);
                let mut vals = Vec::with_capacity(27);
                for dz in -1..=1i64 {
                    for dy in -1..=1i64 {
                        for dx in -1..=1i64 {
                            if let Some(&u) = index.get(&[k[0] + dx, k[1] + dy, k[2] + dz]) {
                                let cu = boxes[u].0;
                                pts.push([(cu[0] - c[0]) / h, (cu[1] - c[1]) / h, (cu[2] - c[2]) / h]);
                                vals.push(mat[u]);
                            }
                        }
                    }
                }
                // quadratic fit (the thesis's), else linear, else the voxel's constant; a fit is
                // kept only if at the member particles it stays within the samples' range (plus
                // a quarter of it): near-degenerate sample geometry (a layer of voxels whose
                // centres differ by a fraction of a voxel, as moving particles make) passes the
                // pivot test but amplifies the values' variation without bound
                let rel = |p: Vec3| [(p[0] - c[0]) / h, (p[1] - c[1]) / h, (p[2] - c[2]) / h];
                let (mut lo_v, mut hi_v) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
                for v in &vals {
                    for d in 0..3 {
                        lo_v[d] = lo_v[d].min(v[d]);
                        hi_v[d] = hi_v[d].max(v[d]);
                    }
                }
                // (a component that is zero up to noise, e.g. by symmetry, gets a margin from the
                // vectors' size so that its noise cannot reject a fit good in the others)
                let size = vals.iter().map(|v| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()).fold(0.0, f64::max);
                let margin: Vec3 = std::array::from_fn(|d| 0.25 * (hi_v[d] - lo_v[d]) + 0.01 * size);
                let range: (Vec3, Vec3) = (std::array::from_fn(|d| lo_v[d] - margin[d]), std::array::from_fn(|d| hi_v[d] + margin[d]));
                let bounded = |vals_at: &[Vec3]| vals_at.iter().all(|v| (0..3).all(|d| v[d] >= range.0[d] && v[d] <= range.1[d]));
                let members = members_of(kept_kv[v]);
                let quad = fit_quadratic(&pts, None, &vals).and_then(|coef| {
                    let v: Vec<Vec3> = members.iter().map(|&i| eval_quadratic(&coef, rel(el.centers[i]))).collect();
                    bounded(&v).then_some((v, VoxelFit::Quadratic(coef)))
                });
                if let Some((values, fit)) = quad {
                    return (fit, range, values, Kind::Quadratic);
                }
                let lin = fit_linear(&pts, None, &vals).and_then(|coef| {
                    let v: Vec<Vec3> = members.iter().map(|&i| eval_linear(&coef, rel(el.centers[i]))).collect();
                    bounded(&v).then_some((v, VoxelFit::Linear(coef)))
                });
                match lin {
                    Some((values, fit)) => (fit, range, values, Kind::Linear),
                    None => (VoxelFit::Constant(mat[v]), range, vec![mat[v]; members.len()], Kind::Constant),
                }
            })
            .collect();
        for (v, (fit, range, values, kind)) in fitted.into_iter().enumerate() {
            match kind {
                Kind::Quadratic => {}
                Kind::Linear => rep.linear_voxels += 1,
                Kind::Constant => rep.constant_voxels += 1,
            }
            fits.push(fit);
            ranges.push(range);
            for (&i, val) in members_of(kept_kv[v]).iter().zip(values) {
                m[i] = val;
            }
        }
        // particles of dropped voxels
        for (kv, k) in keys.iter().enumerate() {
            if index.contains_key(k) {
                continue;
            }
            let mut best: Option<(i64, usize)> = None;
            for dz in -1..=1i64 {
                for dy in -1..=1i64 {
                    for dx in -1..=1i64 {
                        if let Some(&u) = index.get(&[k[0] + dx, k[1] + dy, k[2] + dz]) {
                            let d = dx * dx + dy * dy + dz * dz;
                            if best.is_none_or(|(bd, _)| d < bd) {
                                best = Some((d, u));
                            }
                        }
                    }
                }
            }
            for &i in members_of(kv) {
                m[i] = match best {
                    Some((_, u)) => mat[u],
                    None => {
                        let hsrc = sys.source_h(el.centers[i]);
                        let t = el.tensor(i, el.centers[i]);
                        let c = el.chi[i];
                        [c * hsrc[0] / (1.0 + c * t[0]), c * hsrc[1] / (1.0 + c * t[1]), c * hsrc[2] / (1.0 + c * t[2])]
                    }
                };
            }
        }
        let field = GroupedField { lo, h, index, centre: boxes.iter().map(|b| b.0).collect(), fit: fits, mat, range: ranges, smooth: None };
        Ok((m, sol.report, rep, field))
    }
}

/// D_M of thesis eq. 2.65: one minus the Pearson correlation of two flattened magnetization
/// fields (0 = identical up to an affine map of the values).
pub fn d_m(a: &[Vec3], b: &[Vec3]) -> f64 {
    let n = (3 * a.len()) as f64;
    let fa: Vec<f64> = a.iter().flatten().copied().collect();
    let fb: Vec<f64> = b.iter().flatten().copied().collect();
    let (ma, mb) = (fa.iter().sum::<f64>() / n, fb.iter().sum::<f64>() / n);
    let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
    for (x, y) in fa.iter().zip(&fb) {
        sab += (x - ma) * (y - mb);
        saa += (x - ma) * (x - ma);
        sbb += (y - mb) * (y - mb);
    }
    1.0 - sab / (saa.sqrt() * sbb.sqrt())
}
