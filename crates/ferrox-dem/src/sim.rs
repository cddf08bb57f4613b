//! The DEM time loop: velocity Verlet for translation and rotation, contacts from a Verlet
//! neighbour list (cell list + skin, rebuilt when a particle has moved half the skin), contact
//! history per directed pair, walls, gravity and external loads.
//!
//! Determinism: the particles are cut into slabs of consecutive indices, each at least as long
//! as the farthest any listed pair reaches in index (so a pair's partner j > i is in its
//! owner's slab or the next); the slab length depends on the neighbour list only. The pair
//! pass runs in two phases, the even slabs in parallel and then the odd ones, each slab in
//! order; an odd slab starts as soon as the two even slabs beside it are done, and the closing
//! pass of a slab as soon as the two slabs writing its forces are (`pair_slabs_flow`), so no
//! thread waits at the end of a phase. Each pair (a half list, j > i) is computed once, by its
//! owner i, and summed at once into both particles: two slabs of one phase write disjoint windows (their own slab and the
//! next). Every particle's sum thus comes in one fixed order, Newton's third law holds to the
//! bit and the result does not depend on the number of threads. The slabs are short only when
//! the particles are in a spatial order (the Python API keeps them in cell order); a list
//! reaching across the whole array gives one slab, run on one thread. (Until 2026-12-21 the
//! pass ran blocks of n / 32 particles in one phase, pairs across blocks going through slots
//! that every particle gathered after the pass: 6 % slower on the 1e5 bed in cell order,
//! docs/benchmarks.md.)
//!
//! Memory layout of the pair pass (the hot loop): what a pair reads of its partner is packed
//! into two records, `Near` (position, radius: 32 bytes, read for every listed pair) and
//! `Motion` (velocities at the half step and predicted, spin times radius: 96 bytes, read only
//! for touching pairs), written by the drift of the step before, instead of eight arrays.
//! Each listed pair keeps its dashpot constant (fixed by the masses and materials, computed
//! when the list is built) and a flag saying whether it carries a spring, so that pairs out
//! of contact write nothing.

use crate::contact::ContactModel;
use crate::particles::Particles;
use crate::walls::{Wall, WallShape as WallShapeRef};
use ferrox_core::cells::CellList;
use ferrox_core::quat;
use ferrox_core::vec3::{add, cross, dot, norm, scale, sub, Vec3};
use ferrox_core::{FerroxError, Result};
use rayon::prelude::*;


/// Particles per slab of the pair pass: at least `reach` (the farthest a pair reaches in
/// index), and at least 1/128 of the particles and 64 (slabs too short to be worth a task).
/// A function of the list alone, never of the thread count. A phase ends when its last slab
/// does, so a slab is also the idle tail a thread may wait at the end of each phase.
fn slab_size(n: usize, reach: usize) -> usize {
    reach.max(n.div_ceil(128)).max(64)
}

/// Particles per task of the per-particle passes (kick-drift, gather): enough to amortize a
/// task, few enough to share among threads.
const CHUNK: usize = 1024;

/// The fewest time steps a head-on contact should span before a warning is given.
pub const MIN_STEPS_PER_CONTACT: f64 = 10.0;

/// Loads added to the contact forces at every force evaluation (e.g. magnetic forces), given
/// the current state. Implementations add into `force` / `torque`.
pub trait ExternalLoads: Send {
    fn apply(&mut self, particles: &Particles, time: f64, force: &mut [Vec3], torque: &mut [Vec3]) -> Result<()>;
}

/// The dynamic state of a run, everything a restart needs to continue bit for bit: motion,
/// contact history, neighbour list, wall positions, last forces. The configuration (particles'
/// sizes and masses, contact models, walls' shapes, dt) is rebuilt from the case.
#[derive(Clone, Debug, Default)]
pub struct DemState {
    pub x: Vec<Vec3>,
    pub v: Vec<Vec3>,
    pub omega: Vec<Vec3>,
    pub q: Vec<[f64; 4]>,
    pub time: f64,
    pub step: u64,
    pub rebuilds: u64,
    pub wall_points: Vec<Vec3>,
    pub nl_start: Vec<u64>,
    pub nl_j: Vec<u32>,
    pub nl_shear: Vec<Vec3>,
    pub x_build: Vec<Vec3>,
    pub wall_shear: Vec<Vec3>,
    pub wall_near: Vec<u64>,
    pub force: Vec<Vec3>,
    pub torque: Vec<Vec3>,
    pub forces_valid: bool,
}

pub struct Simulation {
    pub particles: Particles,
    /// Pair table, `pair_models[a * n_materials + b]`, symmetric.
    pub pair_models: Vec<ContactModel>,
    pub n_materials: usize,
    pub walls: Vec<Wall>,
    pub gravity: Vec3,
    pub dt: f64,
    pub time: f64,
    pub step: u64,
    /// Neighbour-list skin [m].
    pub skin: f64,
    /// Optional box the particles must stay in; leaving it stops the run.
    pub bounds: Option<(Vec3, Vec3)>,
    /// Constant external loads per particle [N], [N m].
    ext_force: Vec<Vec3>,
    ext_torque: Vec<Vec3>,
    /// Whether any external load is nonzero (else the pair pass does not read them).
    has_ext: bool,
    /// Total force and torque on each particle at the last evaluation.
    pub force: Vec<Vec3>,
    pub torque: Vec<Vec3>,
    /// Force the particles exert on each wall at the last evaluation [N].
    pub wall_force: Vec<Vec3>,
    pub rebuilds: u64,
    /// Half neighbour list: `nl_j[nl_start[i]..nl_start[i + 1]]` are the partners j > i.
    nl_start: Vec<usize>,
    nl_j: Vec<u32>,
    nl_shear: Vec<Vec3>,
    /// Normal dashpot c = 2 zeta sqrt(k m*) of each listed pair.
    nl_c: Vec<f64>,
    /// Particles per slab of the pair pass (see [`slab_size`]), set at each list build.
    slab: usize,
    /// Per entry: set while the pair touches or carries a spring (to be cleared when it parts).
    e_active: Vec<bool>,
    x_build: Vec<Vec3>,
    /// Tangential springs of particle-wall contacts, `[i * n_walls + w]`.
    wall_shear: Vec<Vec3>,
    /// Per particle, bit w set when wall w may touch it before the next rebuild (walls
    /// beyond the 64th and moving walls are always checked).
    wall_near: Vec<u64>,
    forces_valid: bool,
    near: Vec<Near>,
    motion: Vec<Motion>,
    /// 1 / mass and 1 / inertia of each particle (the kicks multiply).
    inv_mass: Vec<f64>,
    inv_inertia: Vec<f64>,
    /// Set when the last force evaluation also did the next step's kick-drift (the fused
    /// pass of [`Self::run`]): that step's largest squared displacement.
    drifted: Option<f64>,
    /// The packed records the closing pass writes while the pair pass still reads
    /// `near` / `motion` ([`pair_slabs_flow`]); swapped with them after it.
    near_next: Vec<Near>,
    motion_next: Vec<Motion>,
}

/// What a pair reads first of each particle: position and radius.
#[derive(Clone, Copy, Debug, Default)]
#[repr(C, align(32))]
struct Near {
    x: Vec3,
    r: f64,
}

/// What a touching pair reads of each particle: velocity and spin times radius at the half
/// step (they move the tangential spring) and predicted at the full step (the dashpots).
#[derive(Clone, Copy, Debug, Default)]
#[repr(C, align(32))]
struct Motion {
    v: Vec3,
    wr: Vec3,
    vp: Vec3,
    wpr: Vec3,
}

/// `dst` made a copy of `src`, its allocation reused, the copy in parallel pieces (a run's
/// good state at 1e5 balls is ~70 MB; one thread copies it at about half what two do).
fn copy_par<T: Copy + Default + Send + Sync>(dst: &mut Vec<T>, src: &[T]) {
    const PIECE: usize = 1 << 14;
    dst.resize(src.len(), T::default());
    dst.par_chunks_mut(PIECE).zip(src.par_chunks(PIECE)).for_each(|(d, s)| d.copy_from_slice(s));
}

/// Splits `v` into consecutive mutable pieces at the given increasing offsets.
fn split_at_offsets<'a, T>(mut v: &'a mut [T], offsets: &[usize]) -> Vec<&'a mut [T]> {
    let mut out = Vec::with_capacity(offsets.len().saturating_sub(1));
    for w in offsets.windows(2) {
        let (a, b) = v.split_at_mut(w[1] - w[0]);
        out.push(a);
        v = b;
    }
    out
}

/// What one slab of the pair pass returns: its forces on the walls, and whether its owners'
/// forces are all finite.
type SlabOut = (Vec<Vec3>, bool);

/// A pointer that may cross threads: the slab tasks of [`pair_slabs_flow`] each rebuild their
/// own disjoint (or, between dependent tasks, ordered) windows of the arrays from it.
#[derive(Clone, Copy)]
struct SendPtr<T>(*mut T);
// SAFETY: only used by `pair_slabs_flow`, whose tasks touch windows that are disjoint or
// ordered by the done flags (see there)
unsafe impl<T> Send for SendPtr<T> {}
unsafe impl<T> Sync for SendPtr<T> {}

/// The closing pass that [`pair_slabs_flow`] runs as well, slab by slab: what it reads, and
/// the arrays it writes ([`gather_drift_chunk`]'s) whole, from particle 0, the packed records
/// into second buffers (the pair tasks still running read the current ones).
struct FlowDrift<'a, 'b> {
    inp: &'a GatherIn<'a>,
    dr: &'a DriftIn<'a>,
    all: DriftChunk<'b>,
}

/// The pair pass's two phases as one list of tasks taken in order by every thread of the pool:
/// the even slabs, then the odd ones, an odd slab s starting as soon as the even slabs s - 1
/// and s + 1 (the ones whose windows overlap its own) are done, instead of after the whole
/// first phase; then, with `drift`, the closing pass in pieces of each slab, a piece of slab
/// t starting when the slabs t - 1 and t (the only ones writing its forces) are done. Each
/// particle's force is summed in the same order as with a barrier between the phases (its own
/// even slab, or the even slab before, first; then the odd one), so the result is the same
/// bit for bit, for any thread count. Returns each slab's wall forces and finite flag in the
/// phases' order (even slabs, then odd) and the closing pass's largest squared displacement.
///
/// Why not rayon's parallel iterators: with ~5 slabs a phase (the 1e5 bed's list reaches a
/// layer of cells, n / 10 particles) the barrier between the phases left one of two threads
/// idle ~10 % of the pass, measured; rayon has no dependency scheduling to fill that.
#[allow(clippy::too_many_arguments)]
fn pair_slabs_flow(ctx: &PairPass, sl: usize, nslabs: usize, shear: &mut [Vec3], act: &mut [bool], wsh: &mut [Vec3], force: &mut [Vec3], torque: &mut [Vec3], drift: Option<FlowDrift>) -> (Vec<SlabOut>, f64) {
    use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
    use std::sync::Mutex;
    let n = force.len();
    let nw = ctx.walls.len();
    let soff = |s: usize| (s * sl).min(n);
    // tasks in the order they are taken: the even slabs, then the odd ones, then the pieces
    // of the closing pass (slab, first particle, end)
    let order: Vec<usize> = (0..nslabs).step_by(2).chain((1..nslabs).step_by(2)).collect();
    let pieces: Vec<(usize, usize, usize)> = if drift.is_some() {
        (0..nslabs).flat_map(|t| (soff(t)..soff(t + 1)).step_by(CHUNK).map(move |a| (t, a, (a + CHUNK).min(soff(t + 1))))).collect()
    } else {
        Vec::new()
    };
    let tasks = order.len() + pieces.len();
    let next = AtomicUsize::new(0);
    let done: Vec<AtomicBool> = (0..nslabs).map(|_| AtomicBool::new(false)).collect();
    // set by a task that panics, so that the tasks waiting for it stop instead of waiting
    // forever (the panic then reaches the caller through rayon)
    let failed = AtomicBool::new(false);
    struct OnPanic<'f>(&'f AtomicBool);
    impl Drop for OnPanic<'_> {
        fn drop(&mut self) {
            if std::thread::panicking() {
                self.0.store(true, Ordering::Release);
            }
        }
    }
    let wait = |d: usize| {
        let mut spins = 0u32;
        while !done[d].load(Ordering::Acquire) {
            if failed.load(Ordering::Acquire) {
                panic!("a pair-pass task this one waits for panicked");
            }
            spins += 1;
            if spins < 256 {
                std::hint::spin_loop();
            } else {
                std::thread::yield_now();
            }
        }
    };
    let results: Vec<Mutex<Option<SlabOut>>> = (0..nslabs).map(|_| Mutex::new(None)).collect();
    let (p_sh, p_act, p_wsh, p_fo, p_to) = (SendPtr(shear.as_mut_ptr()), SendPtr(act.as_mut_ptr()), SendPtr(wsh.as_mut_ptr()), SendPtr(force.as_mut_ptr()), SendPtr(torque.as_mut_ptr()));
    let dptr = drift.map(|FlowDrift { inp, dr, all: d }| (inp, dr, SendPtr(d.x.as_mut_ptr()), SendPtr(d.v.as_mut_ptr()), SendPtr(d.w.as_mut_ptr()), SendPtr(d.q.as_mut_ptr()), SendPtr(d.ne.as_mut_ptr()), SendPtr(d.mo.as_mut_ptr())));
    let workers = rayon::current_num_threads().min(tasks).max(1);
    let work = |_w: usize| -> f64 {
        let (p_sh, p_act, p_wsh, p_fo, p_to) = (p_sh, p_act, p_wsh, p_fo, p_to);
        let _guard = OnPanic(&failed);
        let mut moved2 = 0.0f64;
        loop {
            let t = next.fetch_add(1, Ordering::Relaxed);
            if t >= tasks {
                break;
            }
            if t >= order.len() {
                let (sl_t, a, b) = pieces[t - order.len()];
                // every pair task comes first in the order, taken by a running thread, so
                // these waits end
                if sl_t > 0 {
                    wait(sl_t - 1);
                }
                wait(sl_t);
                let (inp, dr, px, pv, pw, pq, pne, pmo) = dptr.expect("pieces only with a drift");
                // SAFETY: the pieces are disjoint; the forces and torques of a..b are written
                // only by the slabs t - 1 and t, both done (Acquire above); the other arrays
                // are read or written by this piece alone (the pair tasks read the current
                // packed records, these are the next ones)
                let c = unsafe {
                    let m = b - a;
                    GatherDriftChunk {
                        f: std::slice::from_raw_parts_mut(p_fo.0.add(a), m),
                        t: std::slice::from_raw_parts_mut(p_to.0.add(a), m),
                        d: DriftChunk {
                            i0: a,
                            x: std::slice::from_raw_parts_mut(px.0.add(a), m),
                            v: std::slice::from_raw_parts_mut(pv.0.add(a), m),
                            w: std::slice::from_raw_parts_mut(pw.0.add(a), m),
                            q: std::slice::from_raw_parts_mut(pq.0.add(a), m),
                            ne: std::slice::from_raw_parts_mut(pne.0.add(a), m),
                            mo: std::slice::from_raw_parts_mut(pmo.0.add(a), m),
                        },
                    }
                };
                moved2 = moved2.max(gather_drift_best(inp, dr, c));
                continue;
            }
            let s = order[t];
            let even = s % 2 == 0;
            if !even {
                // the even slabs whose windows overlap this one's: taken before it (every even
                // slab comes first in `order`) by a thread that is running them, so this wait
                // ends
                wait(s - 1);
                if s + 1 < nslabs {
                    wait(s + 1);
                }
            }
            let (i0, i1) = (soff(s), soff(s + 1));
            let w1 = soff(s + 2);
            let (e0, e1) = (ctx.nl_start[i0], ctx.nl_start[i1]);
            // SAFETY: the entries e0..e1 and the wall springs of i0..i1 belong to this slab
            // alone; the window i0..w1 of forces and torques is shared only with the slabs
            // s - 1 and s + 1 of the other parity, and an odd slab runs only after both
            // even ones are done (Acquire above, Release below), so no two tasks touch it at
            // once
            let blk = unsafe {
                Block {
                    i0,
                    i1,
                    e0,
                    shear: std::slice::from_raw_parts_mut(p_sh.0.add(e0), e1 - e0),
                    act: std::slice::from_raw_parts_mut(p_act.0.add(e0), e1 - e0),
                    wsh: std::slice::from_raw_parts_mut(p_wsh.0.add(i0 * nw), (i1 - i0) * nw),
                    fo: std::slice::from_raw_parts_mut(p_fo.0.add(i0), w1 - i0),
                    to: std::slice::from_raw_parts_mut(p_to.0.add(i0), w1 - i0),
                    init: even,
                }
            };
            #[cfg(test)]
            if tests::SLOW_SLABS.load(Ordering::Relaxed) && s % 3 == 0 {
                // (the schedule's test: slabs that finish late, so that a task which did not
                // wait for them would run into their windows)
                std::thread::sleep(std::time::Duration::from_micros(300));
            }
            let r = pair_block(ctx, blk);
            *results[s].lock().expect("no task panics while holding it") = Some(r);
            done[s].store(true, Ordering::Release);
        }
        moved2
    };
    let moved2 = (0..workers).into_par_iter().with_max_len(1).map(work).reduce(|| 0.0, f64::max);
    let out = order.iter().map(|&s| results[s].lock().expect("no task panics while holding it").take().expect("every slab ran")).collect();
    (out, moved2)
}

impl Simulation {
    pub fn new(
        particles: Particles,
        pair_models: Vec<ContactModel>,
        n_materials: usize,
        walls: Vec<Wall>,
        gravity: Vec3,
        dt: f64,
        skin: f64,
    ) -> Result<Simulation> {
        if !(dt.is_finite() && dt > 0.0) {
            return Err(FerroxError::invalid("dt", dt, "a finite number > 0 [s]"));
        }
        if !gravity.iter().all(|g| g.is_finite()) {
            return Err(FerroxError::invalid("gravity", format!("{gravity:?}"), "finite numbers [m/s^2]"));
        }
        if n_materials == 0 || pair_models.len() != n_materials * n_materials {
            return Err(FerroxError::invalid(
                "contact",
                format!("{} pair models for {} materials", pair_models.len(), n_materials),
                "one model per material pair (n_materials^2)",
            ));
        }
        for a in 0..n_materials {
            for b in 0..a {
                if pair_models[a * n_materials + b] != pair_models[b * n_materials + a] {
                    return Err(FerroxError::invalid("contact", format!("pair ({a}, {b})"), "a symmetric pair table"));
                }
            }
        }
        if let Some(i) = particles.material.iter().position(|&m| m as usize >= n_materials) {
            return Err(FerroxError::invalid(
                format!("material[{i}]"),
                particles.material[i],
                format!("an index below the number of materials ({n_materials})"),
            ));
        }
        let rmax = particles.radius.iter().cloned().fold(0.0, f64::max);
        if !(skin.is_finite() && skin >= 0.0) {
            return Err(FerroxError::invalid("skin", skin, "a finite number >= 0 [m]"));
        }
        let skin = if skin == 0.0 { 0.2 * rmax.max(1e-300) } else { skin };
        let n = particles.len();
        let nw = walls.len();
        let mut s = Simulation {
            pair_models,
            n_materials,
            gravity,
            dt,
            time: 0.0,
            step: 0,
            skin,
            bounds: None,
            ext_force: vec![[0.0; 3]; n],
            ext_torque: vec![[0.0; 3]; n],
            has_ext: false,
            force: vec![[0.0; 3]; n],
            torque: vec![[0.0; 3]; n],
            wall_force: vec![[0.0; 3]; nw],
            rebuilds: 0,
            nl_start: vec![0; n + 1],
            nl_j: Vec::new(),
            nl_shear: Vec::new(),
            nl_c: Vec::new(),
            slab: 1,
            e_active: Vec::new(),
            x_build: Vec::new(),
            wall_shear: vec![[0.0; 3]; n * nw],
            wall_near: vec![u64::MAX; n],
            forces_valid: false,
            near: Vec::new(),
            motion: Vec::new(),
            inv_mass: particles.mass.iter().map(|m| 1.0 / m).collect(),
            inv_inertia: particles.inertia.iter().map(|m| 1.0 / m).collect(),
            drifted: None,
            near_next: Vec::new(),
            motion_next: Vec::new(),
            walls,
            particles,
        };
        s.rebuild_neighbors();
        Ok(s)
    }

    /// Head-on contact time of the lightest pair under each model in use, and the number of
    /// steps it spans; a message per model whose contact spans fewer than
    /// [`MIN_STEPS_PER_CONTACT`] steps.
    pub fn timestep_warnings(&self) -> Vec<String> {
        let p = &self.particles;
        let mut out = Vec::new();
        if p.is_empty() {
            return out;
        }
        let mut lightest = vec![f64::INFINITY; self.n_materials];
        for i in 0..p.len() {
            let m = p.material[i] as usize;
            lightest[m] = lightest[m].min(p.mass[i]);
        }
        for a in 0..self.n_materials {
            for b in a..self.n_materials {
                if !lightest[a].is_finite() || !lightest[b].is_finite() {
                    continue;
                }
                let m_eff = lightest[a] * lightest[b] / (lightest[a] + lightest[b]);
                let tc = self.pair_models[a * self.n_materials + b].contact_time(m_eff);
                if self.dt * MIN_STEPS_PER_CONTACT > tc {
                    out.push(format!(
                        "dt = {:.3e} s: a contact between materials {a} and {b} lasts {:.3e} s, only {:.1} steps (fewer than {}); lower dt or raise the mass / lower k",
                        self.dt, tc, tc / self.dt, MIN_STEPS_PER_CONTACT
                    ));
                }
            }
        }
        let mmin = p.mass.iter().cloned().fold(f64::INFINITY, f64::min);
        for (w, wall) in self.walls.iter().enumerate() {
            let tc = wall.model.contact_time(mmin);
            if self.dt * MIN_STEPS_PER_CONTACT > tc {
                out.push(format!(
                    "dt = {:.3e} s: a contact with walls[{w}] lasts {:.3e} s, only {:.1} steps (fewer than {})",
                    self.dt, tc, tc / self.dt, MIN_STEPS_PER_CONTACT
                ));
            }
        }
        out
    }

    fn neighbor_radius(&self) -> f64 {
        let rmax = self.particles.radius.iter().cloned().fold(0.0, f64::max);
        2.0 * rmax + self.skin
    }

    /// Rebuilds the neighbour list (pairs closer than r_i + r_j + skin), carrying the
    /// tangential springs of pairs that stay listed.
    fn rebuild_neighbors(&mut self) {
        let p = &self.particles;
        let n = p.len();
        if n == 0 {
            self.nl_start = vec![0];
            self.x_build.clear();
            return;
        }
        let cells = CellList::build(&p.x, self.neighbor_radius());
        let skin = self.skin;
        let old_start = &self.nl_start;
        let old_j = &self.nl_j;
        let old_s = &self.nl_shear;
        let have_old = old_start.len() == n + 1 && !old_j.is_empty();
        let lists: Vec<(Vec<u32>, Vec<Vec3>)> = (0..n)
            .into_par_iter()
            .map(|i| {
                let xi = p.x[i];
                let ri = p.radius[i];
                let mut js: Vec<u32> = Vec::new();
                cells.for_each_candidate(xi, |j| {
                    if j > i {
                        let d = sub(xi, p.x[j]);
                        let cut = ri + p.radius[j] + skin;
                        if dot(d, d) < cut * cut {
                            js.push(j as u32);
                        }
                    }
                });
                js.sort_unstable();
                let mut sh = vec![[0.0; 3]; js.len()];
                if have_old {
                    let (a, b) = (old_start[i], old_start[i + 1]);
                    let mut k = a;
                    for (e, &j) in js.iter().enumerate() {
                        while k < b && old_j[k] < j {
                            k += 1;
                        }
                        if k < b && old_j[k] == j {
                            sh[e] = old_s[k];
                        }
                    }
                }
                (js, sh)
            })
            .collect();
        let mut start = Vec::with_capacity(n + 1);
        start.push(0);
        for l in &lists {
            start.push(start.last().unwrap() + l.0.len());
        }
        let total = start[n];
        // the lists laid end to end, the particles' rows copied in parallel
        let mut nj = vec![0u32; total];
        let mut ns = vec![[0.0; 3]; total];
        split_at_offsets(&mut nj, &start).into_par_iter().zip(split_at_offsets(&mut ns, &start)).zip(&lists).with_min_len(256).for_each(|((dj, ds), (js, sh))| {
            dj.copy_from_slice(js);
            ds.copy_from_slice(sh);
        });
        self.nl_start = start;
        self.nl_j = nj;
        self.nl_shear = ns;
        // walls within reach until the next rebuild: gap < r + skin / 2 (a particle moves less
        // than skin / 2 before it); moving planes are always checked
        let walls = &self.walls;
        self.wall_near = p
            .x
            .par_iter()
            .zip(p.radius.par_iter())
            .map(|(x, r)| {
                let mut m = 0u64;
                for (w, wall) in walls.iter().enumerate() {
                    let moving = matches!(wall.shape, WallShapeRef::Plane { velocity, .. } if velocity != [0.0; 3]);
                    if w >= 64 || moving || wall.gap(*x).0 < r + skin {
                        m |= 1u64 << w.min(63);
                    }
                }
                if walls.len() > 64 {
                    m |= 1u64 << 63;
                }
                m
            })
            .collect();
        self.x_build = p.x.clone();
        self.rebuilds += 1;
        self.derive_pair_data();
    }

    /// What follows from the neighbour list: the slab length of the pair pass, the pairs'
    /// dashpot constants, and the flags (set where a spring is carried, so that it is cleared
    /// when the pair parts).
    fn derive_pair_data(&mut self) {
        let n = self.particles.len();
        let nj = &self.nl_j;
        // the slabs of the pair pass: at least as long as the farthest any pair reaches in
        // index (each list is sorted, so its last partner is its farthest), so that a pair's
        // partner is in its owner's slab or the next
        let reach = (0..n).filter(|&i| self.nl_start[i + 1] > self.nl_start[i]).map(|i| nj[self.nl_start[i + 1] - 1] as usize - i).max().unwrap_or(0);
        self.slab = slab_size(n, reach);
        let p = &self.particles;
        let (models, nm) = (&self.pair_models, self.n_materials);
        // (each entry on its own, the particles' rows in parallel)
        let mut c = vec![0.0; nj.len()];
        split_at_offsets(&mut c, &self.nl_start).into_par_iter().enumerate().with_min_len(256).for_each(|(i, row)| {
            for (ce, &j) in row.iter_mut().zip(&nj[self.nl_start[i]..self.nl_start[i + 1]]) {
                let j = j as usize;
                let m_eff = p.mass[i] * p.mass[j] / (p.mass[i] + p.mass[j]);
                *ce = models[p.material[i] as usize * nm + p.material[j] as usize].damping(m_eff);
            }
        });
        self.nl_c = c;
        self.e_active = self.nl_shear.par_iter().with_min_len(4096).map(|s| *s != [0.0; 3]).collect();
    }

    /// Fills the packed records from the particles, with the predicted velocities equal to the
    /// current ones (the first evaluation, or after the state was changed from outside).
    fn pack_current(&mut self) {
        let p = &self.particles;
        let n = p.len();
        self.near = (0..n).map(|i| Near { x: p.x[i], r: p.radius[i] }).collect();
        self.motion = (0..n)
            .map(|i| {
                let r = p.radius[i];
                let vp = if p.fixed_translation[i] { [0.0; 3] } else { p.v[i] };
                let wp = if p.fixed_rotation[i] { [0.0; 3] } else { p.omega[i] };
                Motion { v: p.v[i], wr: scale(p.omega[i], r), vp, wpr: scale(wp, r) }
            })
            .collect();
    }

    /// Contact, wall, gravity and external forces at the current state. The stored velocities
    /// are those at the half step (velocity Verlet's half kick): they move the tangential
    /// springs (midpoint rule), while the dashpots get `v_pred`, the full-step prediction
    /// v + dt/2 a(t - dt) made by [`Self::kick_drift`], so that damping does not lag by half a
    /// step. Without `predicted` (the first evaluation) the dashpots get the velocities.
    ///
    /// With `kick = Some(h)`, velocity Verlet's closing half kick by h follows (fused with the
    /// gather when there are no external loads).
    ///
    /// With `drift_next` as well (and no external loads), the next step's half kick and drift
    /// join that pass ([`gather_drift_chunk`]); [`Self::step_inner`] then skips its kick-drift.
    fn compute_forces(&mut self, ext: &mut Option<&mut dyn ExternalLoads>, predicted: bool, kick: Option<f64>, drift_next: bool) -> Result<()> {
        let n = self.particles.len();
        if !predicted || self.near.len() != n || self.motion.len() != n {
            self.pack_current();
        }
        let nw = self.walls.len();
        let dt = self.dt;
        let nm = self.n_materials;
        let g = self.gravity;
        let sl = self.slab.max(1);
        let nslabs = n.div_ceil(sl);
        // without external loads, the closing half kick in one pass after the forces
        let kick_now = if ext.is_none() { kick } else { None };
        let fuse = drift_next && kick_now.is_some();
        let ctx = PairPass {
            near: &self.near,
            motion: &self.motion,
            nl_start: &self.nl_start,
            nl_j: &self.nl_j,
            nl_c: &self.nl_c,
            wall_near: &self.wall_near,
            walls: &self.walls,
            models: &self.pair_models,
            n_materials: nm,
            mass: &self.particles.mass,
            material: &self.particles.material,
            ext: if self.has_ext { Some((&self.ext_force, &self.ext_torque)) } else { None },
            gravity: g,
            dt,
        };
        // Two phases over slabs of consecutive particles, each at least as long as any pair
        // reaches (see `slab`): first the even slabs, then the odd ones, each slab computing the
        // pairs its particles own and summing each into both particles at once, its partner in
        // the same slab or the next. Two slabs of one phase write disjoint windows (slab s and
        // s + 1), so they run in parallel, each in order; an odd slab waits only for the two
        // even ones beside it, and the closing pass of a slab only for the two slabs that write
        // its forces ([`pair_slabs_flow`]); which thread takes a slab does not change its result.
        let (partial, drifted) = if fuse {
            let (px, pv, pw, pq) = (&mut self.particles.x, &mut self.particles.v, &mut self.particles.omega, &mut self.particles.q);
            let kd = KickData { radius: &self.particles.radius, inv_m: &self.inv_mass, inv_i: &self.inv_inertia, ft: &self.particles.fixed_translation, fr: &self.particles.fixed_rotation };
            let inp = GatherIn { kd, kick: kick_now };
            let dr = DriftIn { force: &[], torque: &[], x_build: &self.x_build, kd, h: 0.5 * dt, dt };
            self.near_next.resize(n, Near::default());
            self.motion_next.resize(n, Motion::default());
            let fd = FlowDrift { inp: &inp, dr: &dr, all: DriftChunk { i0: 0, x: px, v: pv, w: pw, q: pq, ne: &mut self.near_next, mo: &mut self.motion_next } };
            let (out, m2) = pair_slabs_flow(&ctx, sl, nslabs, &mut self.nl_shear, &mut self.e_active, &mut self.wall_shear, &mut self.force, &mut self.torque, Some(fd));
            (out, Some(m2))
        } else {
            (pair_slabs_flow(&ctx, sl, nslabs, &mut self.nl_shear, &mut self.e_active, &mut self.wall_shear, &mut self.force, &mut self.torque, None).0, None)
        };
        let mut wf = vec![[0.0; 3]; nw];
        let owners_finite = partial.iter().all(|p| p.1);
        for (ws, _) in &partial {
            for w in 0..nw {
                wf[w] = add(wf[w], ws[w]);
            }
        }
        self.wall_force = wf;
        let p = &mut self.particles;
        let (radius, inv_m, inv_i, ft, fr) = (&p.radius, &self.inv_mass, &self.inv_inertia, &p.fixed_translation, &p.fixed_rotation);
        let kd = KickData { radius, inv_m, inv_i, ft, fr };
        let inp = GatherIn { kd, kick: kick_now };
        if let Some(m2) = drifted {
            // the closing pass ran with the pair pass, its packed records into the second buffers
            std::mem::swap(&mut self.near, &mut self.near_next);
            std::mem::swap(&mut self.motion, &mut self.motion_next);
            self.drifted = Some(m2);
        } else if kick_now.is_some() {
            self.force
                .par_chunks_mut(CHUNK)
                .zip(self.torque.par_chunks_mut(CHUNK))
                .zip(p.v.par_chunks_mut(CHUNK))
                .zip(p.omega.par_chunks_mut(CHUNK))
                .enumerate()
                .for_each(|(c, (((f, t), v), w))| gather_best(&inp, GatherChunk { i0: c * CHUNK, f, t, v, w }));
        }
        let ok = owners_finite;
        // the quick checks are sums, which may also overflow: look at each force
        let bad = if ok { None } else { self.force.iter().zip(&self.torque).position(|(f, t)| !f.iter().chain(t.iter()).all(|c| c.is_finite())) };
        if let Some(i) = bad {
            return Err(FerroxError::Numerical {
                context: format!("DEM step {} (t = {:.6e} s)", self.step, self.time),
                detail: format!("non-finite force on particle {i} at {:?}", self.particles.x[i]),
            });
        }
        if let Some(e) = ext.as_mut() {
            e.apply(&self.particles, self.time, &mut self.force, &mut self.torque)?;
            if let Some(h) = kick {
                self.kick(h);
            }
        }
        self.forces_valid = true;
        Ok(())
    }

    /// Half kick, drift and the full-step velocity prediction for the dashpots, in one pass;
    /// returns the largest squared displacement since the neighbour list was built.
    fn kick_drift(&mut self) -> f64 {
        let dt = self.dt;
        let h = 0.5 * dt;
        let n = self.particles.len();
        self.near.resize(n, Near::default());
        self.motion.resize(n, Motion::default());
        let p = &mut self.particles;
        let (force, torque, xb) = (&self.force, &self.torque, &self.x_build);
        let (inv_m, inv_i, radius, ft, fr) = (&self.inv_mass, &self.inv_inertia, &p.radius, &p.fixed_translation, &p.fixed_rotation);
        let inp = DriftIn { force, torque, x_build: xb, kd: KickData { radius, inv_m, inv_i, ft, fr }, h, dt };
        p.x.par_chunks_mut(CHUNK)
            .zip(p.v.par_chunks_mut(CHUNK))
            .zip(p.omega.par_chunks_mut(CHUNK))
            .zip(p.q.par_chunks_mut(CHUNK))
            .zip(self.near.par_chunks_mut(CHUNK))
            .zip(self.motion.par_chunks_mut(CHUNK))
            .enumerate()
            .map(|(c, (((((x, v), w), q), ne), mo))| drift_best(&inp, DriftChunk { i0: c * CHUNK, x, v, w, q, ne, mo }))
            .reduce(|| 0.0, f64::max)
    }

    fn kick(&mut self, h: f64) {
        let p = &mut self.particles;
        let (force, torque) = (&self.force, &self.torque);
        let (inv_m, inv_i, ft, fr) = (&self.inv_mass, &self.inv_inertia, &p.fixed_translation, &p.fixed_rotation);
        p.v.par_iter_mut()
            .zip(p.omega.par_iter_mut())
            .enumerate()
            .with_min_len(1024)
            .for_each(|(i, (v, w))| kick_one(v, w, force[i], torque[i], h, inv_m[i], inv_i[i], ft[i], fr[i]));
    }

    /// A particle moving more than its radius in one step, or leaving `bounds`.
    fn check_motion(&self) -> Result<()> {
        let p = &self.particles;
        let dt = self.dt;
        let bad = (0..p.len()).into_par_iter().find_first(|&i| {
            let step = norm(p.v[i]) * dt;
            let out = match self.bounds {
                Some((lo, hi)) => (0..3).any(|d| !(p.x[i][d] >= lo[d] && p.x[i][d] <= hi[d])),
                None => false,
            };
            !(step <= p.radius[i]) || out
        });
        if let Some(i) = bad {
            let step = norm(p.v[i]) * dt;
            let why = if !(step <= p.radius[i]) {
                format!("particle {i} moves {step:.3e} m in one step, more than its radius {:.3e} m (dt too large or the run is unstable)", p.radius[i])
            } else {
                format!("particle {i} left the bounds {:?} (at {:?})", self.bounds.unwrap(), p.x[i])
            };
            return Err(FerroxError::Numerical { context: format!("DEM step {} (t = {:.6e} s)", self.step, self.time), detail: why });
        }
        Ok(())
    }

    /// Evaluates the forces (and the external loads) at the current state without stepping,
    /// if they are not current.
    pub fn prime(&mut self, mut ext: Option<&mut dyn ExternalLoads>) -> Result<()> {
        if !self.forces_valid {
            self.compute_forces(&mut ext, false, None, false)?;
        }
        Ok(())
    }

    /// One velocity-Verlet step: half kick, drift, forces at the new positions (with the
    /// half-step velocities in the dashpots and the tangential spring), half kick.
    pub fn step_once(&mut self, ext: &mut Option<&mut dyn ExternalLoads>) -> Result<()> {
        self.step_inner(ext, false)
    }

    /// [`Self::step_once`]; with `drift_next`, the next step's half kick and drift are done in
    /// the closing pass (the state is then mid-step until that step runs: only [`Self::run`]
    /// asks for it, for a step that is followed by another with no look at the state between).
    fn step_inner(&mut self, ext: &mut Option<&mut dyn ExternalLoads>, drift_next: bool) -> Result<()> {
        if !self.forces_valid {
            self.drifted = None;
            self.compute_forces(ext, false, None, false)?;
        }
        let h = 0.5 * self.dt;
        let moved2 = match self.drifted.take() {
            Some(m) => m,
            None => self.kick_drift(),
        };
        for w in &mut self.walls {
            w.advance(self.dt);
        }
        if moved2 > 0.25 * self.skin * self.skin {
            self.rebuild_neighbors();
        }
        self.time += self.dt;
        self.step += 1;
        self.compute_forces(ext, true, Some(h), drift_next)?;
        Ok(())
    }

    /// Advances `steps` steps. On instability (non-finite force, a particle jumping more than
    /// its radius in a step, or leaving `bounds`) the state is put back to the last good one
    /// (checked every `check_every` steps) and the error names the step and particle.
    pub fn run(&mut self, steps: u64, check_every: u64, ext: Option<&mut dyn ExternalLoads>) -> Result<()> {
        // run the loop itself on a pool thread: parallel loops started from there need no
        // hand-off to another thread (with one thread they run inline)
        let (r, ()) = rayon::join(|| self.run_steps(steps, check_every, ext), || ());
        r
    }

    fn run_steps(&mut self, steps: u64, check_every: u64, mut ext: Option<&mut dyn ExternalLoads>) -> Result<()> {
        let check_every = check_every.max(1);
        let mut good = self.state();
        for k in 0..steps {
            // the next step's kick-drift joins this step's closing pass unless the state is
            // looked at after this step (a check, the good copy, the end of the run)
            let fuse = (k + 1) % check_every != 0 && k + 1 < steps;
            let r = self.step_inner(&mut ext, fuse).and_then(|_| {
                if (k + 1) % check_every == 0 || k + 1 == steps {
                    self.check_motion()
                } else {
                    Ok(())
                }
            });
            if let Err(e) = r {
                let (gs, gt) = (good.step, good.time);
                self.set_state(&good).expect("a state taken from this simulation fits it");
                return Err(match e {
                    FerroxError::Numerical { context, detail } => FerroxError::Numerical {
                        context,
                        detail: format!("{detail}; state put back to step {gs} (t = {gt:.6e} s)"),
                    },
                    other => other,
                });
            }
            // (after the last step the good state is not needed again)
            if (k + 1) % check_every == 0 && k + 1 < steps {
                self.state_into(&mut good);
            }
        }
        Ok(())
    }

    /// Translational plus rotational kinetic energy [J].
    pub fn kinetic_energy(&self) -> f64 {
        let p = &self.particles;
        (0..p.len())
            .map(|i| 0.5 * p.mass[i] * dot(p.v[i], p.v[i]) + 0.5 * p.inertia[i] * dot(p.omega[i], p.omega[i]))
            .sum()
    }

    /// Gravitational potential energy -sum m g . x [J] (zero at the origin).
    pub fn gravity_energy(&self) -> f64 {
        let p = &self.particles;
        (0..p.len()).map(|i| -p.mass[i] * dot(self.gravity, p.x[i])).sum()
    }

    /// Energy stored in the normal and tangential contact springs [J].
    pub fn elastic_energy(&self) -> f64 {
        let p = &self.particles;
        let nm = self.n_materials;
        let nw = self.walls.len();
        let mut e = 0.0;
        for i in 0..p.len() {
            for k in self.nl_start[i]..self.nl_start[i + 1] {
                let j = self.nl_j[k] as usize;
                let d = norm(sub(p.x[i], p.x[j]));
                let delta = p.radius[i] + p.radius[j] - d;
                if delta > 0.0 {
                    let m = &self.pair_models[p.material[i] as usize * nm + p.material[j] as usize];
                    let s = self.nl_shear[k];
                    e += 0.5 * (m.k_normal * delta * delta + m.k_tangential * dot(s, s));
                }
            }
            for (w, wall) in self.walls.iter().enumerate() {
                let (gap, _, _) = wall.gap(p.x[i]);
                let delta = p.radius[i] - gap;
                if delta > 0.0 {
                    let s = self.wall_shear[i * nw + w];
                    e += 0.5 * (wall.model.k_normal * delta * delta + wall.model.k_tangential * dot(s, s));
                }
            }
        }
        e
    }

    /// Number of touching particle pairs and particle-wall contacts.
    pub fn contact_counts(&self) -> (usize, usize) {
        let p = &self.particles;
        let mut pairs = 0;
        for i in 0..p.len() {
            for k in self.nl_start[i]..self.nl_start[i + 1] {
                let j = self.nl_j[k] as usize;
                let s = p.radius[i] + p.radius[j];
                let d = sub(p.x[i], p.x[j]);
                if dot(d, d) < s * s {
                    pairs += 1;
                }
            }
        }
        let mut walls = 0;
        for i in 0..p.len() {
            for wall in &self.walls {
                if wall.gap(p.x[i]).0 < p.radius[i] {
                    walls += 1;
                }
            }
        }
        (pairs, walls)
    }

    /// The dynamic state (for a checkpoint).
    pub fn state(&self) -> DemState {
        let mut s = DemState::default();
        self.state_into(&mut s);
        s
    }

    /// [`Self::state`] written into `s`, reusing its arrays' allocations (the run loop keeps
    /// its last good state this way: at 1e5 balls a state is ~70 MB, and fresh arrays every
    /// check cost their page faults on top of the copy).
    ///
    /// The arrays are copied in parallel, and the neighbour list's structure (its partners, the
    /// positions it was built at, the walls' near bits) only when `s` holds another list than
    /// this one: a state of this simulation with the same rebuild count and size has the same
    /// list, since every rebuild counts (the springs are copied always). Only the run loop
    /// writes over a state, within one run, where nothing but a rebuild changes the near bits
    /// (`walls_changed` resets them between runs).
    fn state_into(&self, s: &mut DemState) {
        let p = &self.particles;
        let same_list = s.rebuilds == self.rebuilds && s.x.len() == p.x.len() && s.nl_j.len() == self.nl_j.len() && s.nl_start.len() == self.nl_start.len();
        copy_par(&mut s.x, &p.x);
        copy_par(&mut s.v, &p.v);
        copy_par(&mut s.omega, &p.omega);
        copy_par(&mut s.q, &p.q);
        s.time = self.time;
        s.step = self.step;
        s.rebuilds = self.rebuilds;
        s.wall_points.clear();
        s.wall_points.extend(self.walls.iter().map(|w| match &w.shape {
            WallShapeRef::Plane { point, .. } => *point,
            WallShapeRef::Cylinder { point, .. } => *point,
        }));
        if !same_list {
            s.nl_start.clear();
            s.nl_start.extend(self.nl_start.iter().map(|&v| v as u64));
            copy_par(&mut s.nl_j, &self.nl_j);
            copy_par(&mut s.x_build, &self.x_build);
            copy_par(&mut s.wall_near, &self.wall_near);
        }
        copy_par(&mut s.nl_shear, &self.nl_shear);
        copy_par(&mut s.wall_shear, &self.wall_shear);
        copy_par(&mut s.force, &self.force);
        copy_par(&mut s.torque, &self.torque);
        s.forces_valid = self.forces_valid;
    }

    /// Puts back a state taken by [`Self::state`] from a simulation built the same way.
    pub fn set_state(&mut self, s: &DemState) -> Result<()> {
        let n = self.particles.len();
        let nw = self.walls.len();
        // a kick-drift done ahead belongs to the state being replaced
        self.drifted = None;
        let bad = |what: &str, got: usize, want: usize| FerroxError::invalid(format!("checkpoint {what}"), got, format!("{want} (this simulation's size)"));
        for (what, got) in [("x", s.x.len()), ("v", s.v.len()), ("omega", s.omega.len()), ("q", s.q.len()), ("x_build", s.x_build.len()), ("force", s.force.len()), ("torque", s.torque.len()), ("wall_near", s.wall_near.len())] {
            if got != n {
                return Err(bad(what, got, n));
            }
        }
        if s.nl_start.len() != n + 1 {
            return Err(bad("nl_start", s.nl_start.len(), n + 1));
        }
        // the rows' offsets start at 0 and never decrease (the pair data is split at them)
        if s.nl_start[0] != 0 || s.nl_start.windows(2).any(|w| w[1] < w[0]) {
            return Err(FerroxError::invalid("checkpoint nl_start", "offsets not starting at 0 or decreasing", "row offsets from 0, non-decreasing"));
        }
        let ne = *s.nl_start.last().unwrap() as usize;
        if s.nl_j.len() != ne || s.nl_shear.len() != ne || s.nl_j.iter().any(|&j| j as usize >= n) {
            return Err(bad("nl_j", s.nl_j.len(), ne));
        }
        if s.wall_points.len() != nw || s.wall_shear.len() != n * nw {
            return Err(bad("walls", s.wall_points.len(), nw));
        }
        let p = &mut self.particles;
        p.x = s.x.clone();
        p.v = s.v.clone();
        p.omega = s.omega.clone();
        p.q = s.q.clone();
        self.time = s.time;
        self.step = s.step;
        self.rebuilds = s.rebuilds;
        for (w, pt) in self.walls.iter_mut().zip(&s.wall_points) {
            match &mut w.shape {
                WallShapeRef::Plane { point, .. } => *point = *pt,
                WallShapeRef::Cylinder { point, .. } => *point = *pt,
            }
        }
        self.nl_start = s.nl_start.iter().map(|&v| v as usize).collect();
        self.nl_j = s.nl_j.clone();
        self.nl_shear = s.nl_shear.clone();
        self.derive_pair_data();
        self.x_build = s.x_build.clone();
        self.wall_shear = s.wall_shear.clone();
        self.wall_near = s.wall_near.clone();
        self.force = s.force.clone();
        self.torque = s.torque.clone();
        self.forces_valid = s.forces_valid;
        Ok(())
    }

    /// Replaces positions (e.g. after building a bed elsewhere); contact history is cleared.
    pub fn reset_contacts(&mut self) {
        self.nl_j.clear();
        self.nl_shear.clear();
        self.wall_shear.iter_mut().for_each(|s| *s = [0.0; 3]);
        self.rebuild_neighbors();
        self.forces_valid = false;
    }

    /// After a wall was moved or set moving from outside: check every wall until the next
    /// neighbour-list rebuild.
    pub fn walls_changed(&mut self) {
        self.wall_near.iter_mut().for_each(|m| *m = u64::MAX);
        self.forces_valid = false;
    }

    /// Sets constant external loads per particle, force [N] and torque [N m], added at every
    /// force evaluation.
    pub fn set_external_loads(&mut self, force: Vec<Vec3>, torque: Vec<Vec3>) -> Result<()> {
        let n = self.particles.len();
        for (what, v) in [("external force", &force), ("external torque", &torque)] {
            if v.len() != n {
                return Err(FerroxError::invalid(what, format!("{} rows", v.len()), format!("one per particle ({n})")));
            }
            if let Some(i) = v.iter().position(|r| !r.iter().all(|c| c.is_finite())) {
                return Err(FerroxError::invalid(format!("{what}[{i}]"), format!("{:?}", v[i]), "finite numbers"));
            }
        }
        self.has_ext = force.iter().chain(&torque).any(|r| *r != [0.0; 3]);
        self.ext_force = force;
        self.ext_torque = torque;
        self.forces_valid = false;
        Ok(())
    }

    /// The constant external loads per particle: force [N] and torque [N m].
    pub fn external_loads(&self) -> (&[Vec3], &[Vec3]) {
        (&self.ext_force, &self.ext_torque)
    }

    /// Marks the forces stale (after the state or the loads were changed from outside).
    pub fn invalidate_forces(&mut self) {
        self.forces_valid = false;
    }
}

/// What the kicks read of each particle besides its force and torque.
#[derive(Clone, Copy)]
struct KickData<'a> {
    radius: &'a [f64],
    inv_m: &'a [f64],
    inv_i: &'a [f64],
    ft: &'a [bool],
    fr: &'a [bool],
}

/// What the closing pass reads (it once also gathered the shares of pairs across blocks).
struct GatherIn<'a> {
    kd: KickData<'a>,
    /// The closing half kick to apply after the gather, if any.
    kick: Option<f64>,
}

/// The particles `i0..` one gather task completes.
struct GatherChunk<'b> {
    i0: usize,
    f: &'b mut [Vec3],
    t: &'b mut [Vec3],
    v: &'b mut [Vec3],
    w: &'b mut [Vec3],
}

/// The closing half kick of each particle of the chunk (its force is complete: the pair
/// pass checked it finite).
#[inline(always)]
fn gather_chunk(inp: &GatherIn, c: GatherChunk) {
    let h = inp.kick.expect("the kick pass closes a step");
    let kd = &inp.kd;
    for (k, (((f, t), v), w)) in c.f.iter_mut().zip(c.t.iter_mut()).zip(c.v.iter_mut()).zip(c.w.iter_mut()).enumerate() {
        let i = c.i0 + k;
        kick_one(v, w, *f, *t, h, kd.inv_m[i], kd.inv_i[i], kd.ft[i], kd.fr[i]);
    }
}

/// The particles one fused gather + kicks + drift task completes (`f`, `t`) and moves (`d`).
struct GatherDriftChunk<'b> {
    f: &'b mut [Vec3],
    t: &'b mut [Vec3],
    d: DriftChunk<'b>,
}

/// One pass for two: the closing half kick of this step ([`gather_chunk`]) and the opening
/// half kick and drift of the next ([`drift_chunk`]), particle by particle: each particle's
/// force is complete after the pair pass, and nothing else reads it before the next step.
/// The same operations in the same order as the two passes, so the same bits; the passes'
/// second stream over the particles (forces, velocities, masses) is saved.
/// Returns the largest squared displacement.
#[inline(always)]
fn gather_drift_chunk(inp: &GatherIn, dr: &DriftIn, c: GatherDriftChunk) -> f64 {
    let h = inp.kick.expect("the fused pass closes a step");
    let mut moved2 = 0.0f64;
    let DriftChunk { i0, x, v, w, q, ne, mo } = c.d;
    let items = c.f.iter_mut().zip(c.t.iter_mut()).zip(x.iter_mut()).zip(v.iter_mut()).zip(w.iter_mut()).zip(q.iter_mut()).zip(ne.iter_mut()).zip(mo.iter_mut());
    for (k, (((((((f, t), x), v), w), q), ne), mo)) in items.enumerate() {
        let i = i0 + k;
        let kd = &inp.kd;
        kick_one(v, w, *f, *t, h, kd.inv_m[i], kd.inv_i[i], kd.ft[i], kd.fr[i]);
        moved2 = moved2.max(drift_one(dr, i, *f, *t, x, v, w, q, ne, mo));
    }
    moved2
}

ferrox_core::with_best_simd!(fn gather_drift_best(inp: &GatherIn, dr: &DriftIn, c: GatherDriftChunk) -> f64 = gather_drift_chunk);

ferrox_core::with_best_simd!(fn gather_best(inp: &GatherIn, c: GatherChunk) -> () = gather_chunk);

/// What the kick-drift reads (`force` and `torque` only by [`drift_chunk`]: the fused pass
/// hands [`drift_one`] the forces it has just completed).
struct DriftIn<'a> {
    force: &'a [Vec3],
    torque: &'a [Vec3],
    x_build: &'a [Vec3],
    kd: KickData<'a>,
    h: f64,
    dt: f64,
}

/// The particles `i0..` one kick-drift task moves.
struct DriftChunk<'b> {
    i0: usize,
    x: &'b mut [Vec3],
    v: &'b mut [Vec3],
    w: &'b mut [Vec3],
    q: &'b mut [[f64; 4]],
    ne: &'b mut [Near],
    mo: &'b mut [Motion],
}

/// Half kick, drift, orientation and the full-step prediction of a chunk of particles, and
/// the packed records the pair pass reads; returns the largest squared displacement since
/// the last neighbour-list build.
#[inline(always)]
fn drift_chunk(inp: &DriftIn, c: DriftChunk) -> f64 {
    let mut moved2 = 0.0f64;
    let items = c.x.iter_mut().zip(c.v.iter_mut()).zip(c.w.iter_mut()).zip(c.q.iter_mut()).zip(c.ne.iter_mut()).zip(c.mo.iter_mut());
    for (k, (((((x, v), w), q), ne), mo)) in items.enumerate() {
        let i = c.i0 + k;
        moved2 = moved2.max(drift_one(inp, i, inp.force[i], inp.torque[i], x, v, w, q, ne, mo));
    }
    moved2
}

/// Half kick, drift, orientation and the full-step prediction of particle i under force `f`
/// and torque `t`, and its packed records; returns its squared displacement since the last
/// neighbour-list build.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn drift_one(inp: &DriftIn, i: usize, f: Vec3, t: Vec3, x: &mut Vec3, v: &mut Vec3, w: &mut Vec3, q: &mut [f64; 4], ne: &mut Near, mo: &mut Motion) -> f64 {
    let KickData { radius, inv_m, inv_i, ft, fr } = inp.kd;
    let (h, dt) = (inp.h, inp.dt);
    let r = radius[i];
    let vp;
    if ft[i] {
        *v = [0.0; 3];
        vp = [0.0; 3];
    } else {
        let a = scale(f, h * inv_m[i]);
        *v = add(*v, a);
        *x = add(*x, scale(*v, dt));
        vp = add(*v, a);
    }
    let wp;
    if fr[i] {
        *w = [0.0; 3];
        wp = [0.0; 3];
    } else {
        let b = scale(t, h * inv_i[i]);
        *w = add(*w, b);
        if w[0] != 0.0 || w[1] != 0.0 || w[2] != 0.0 {
            *q = quat::advance(*q, *w, dt);
        }
        wp = add(*w, b);
    }
    *ne = Near { x: *x, r };
    *mo = Motion { v: *v, wr: scale(*w, r), vp, wpr: scale(wp, r) };
    let d = sub(*x, inp.x_build[i]);
    dot(d, d)
}

ferrox_core::with_best_simd!(fn drift_best(inp: &DriftIn, c: DriftChunk) -> f64 = drift_chunk);

ferrox_core::with_best_simd!(fn pair_block(ctx: &PairPass, blk: Block) -> (Vec<Vec3>, bool) = PairPass::run);

/// What the pair pass of one slab reads (shared by all slabs).
struct PairPass<'a> {
    near: &'a [Near],
    motion: &'a [Motion],
    nl_start: &'a [usize],
    nl_j: &'a [u32],
    nl_c: &'a [f64],
    wall_near: &'a [u64],
    walls: &'a [Wall],
    models: &'a [ContactModel],
    n_materials: usize,
    mass: &'a [f64],
    material: &'a [u16],
    /// Constant external forces and torques, when any is nonzero.
    ext: Option<(&'a [Vec3], &'a [Vec3])>,
    gravity: Vec3,
    dt: f64,
}

/// What the pair pass of one slab writes: its particles `i0..i1` and their list entries
/// from `e0` on.
struct Block<'b> {
    i0: usize,
    i1: usize,
    e0: usize,
    shear: &'b mut [Vec3],
    act: &'b mut [bool],
    wsh: &'b mut [Vec3],
    /// Forces and torques of the window from i0: this slab and the next.
    fo: &'b mut [Vec3],
    to: &'b mut [Vec3],
    /// Set in the first phase: the window's forces start from gravity and external loads.
    init: bool,
}

impl PairPass<'_> {
    /// Contact, wall, gravity and external forces of one slab: each pair owned by a particle
    /// of the slab is computed once and summed at once into its owner and its partner (in the
    /// slab or the next). Returns the slab's forces on the walls and whether all its owners'
    /// forces are finite (a non-finite pair force makes its owner's so).
    #[inline(always)]
    fn run(&self, blk: Block) -> (Vec<Vec3>, bool) {
        let Block { i0, i1, e0, shear, act, wsh, fo, to, init } = blk;
        let nw = self.walls.len();
        let nm = self.n_materials;
        let dt = self.dt;
        let mut wall_sum = vec![[0.0; 3]; nw];
        let rng = i0..i1;
        if init {
            // the whole window: this slab's particles and the next slab's, which it is the first
            // to write
            let win = i0..i0 + fo.len();
            for (f, m) in fo.iter_mut().zip(&self.mass[win.clone()]) {
                *f = scale(self.gravity, *m);
            }
            match self.ext {
                Some((ef, et)) => {
                    for ((f, t), (ef, et)) in fo.iter_mut().zip(to.iter_mut()).zip(ef[win.clone()].iter().zip(&et[win.clone()])) {
                        *f = add(*f, *ef);
                        *t = *et;
                    }
                }
                None => to.iter_mut().for_each(|t| *t = [0.0; 3]),
            }
        }
        let mut check = 0.0;
        for (li, i) in rng.enumerate() {
            let Near { x: xi, r: ri } = self.near[i];
            let me = self.motion[i];
            let mrow = &self.models[self.material[i] as usize * nm..][..nm];
            // gravity, external loads and the shares of the pairs owned by earlier particles
            // of this slab (in the second phase also of the slab before; partners come after
            // their owners)
            let mut fi = fo[li];
            // tangential torques per unit radius, scaled by r_i once
            let mut tpr = [0.0; 3];
            let (ea, eb) = (self.nl_start[i], self.nl_start[i + 1]);
            let entries = self.nl_j[ea..eb]
                .iter()
                .zip(&self.nl_c[ea..eb])
                .zip(shear[ea - e0..eb - e0].iter_mut().zip(act[ea - e0..eb - e0].iter_mut()));
            for ((&j, &c), (s, active)) in entries {
                let j = j as usize;
                debug_assert!(j < self.near.len());
                // SAFETY: list entries are particle indices (< n), checked when the list is
                // built and when a checkpoint is loaded
                let Near { x: xj, r: rj } = unsafe { *self.near.get_unchecked(j) };
                let dx = sub(xi, xj);
                let sum_r = ri + rj;
                let d2 = dot(dx, dx);
                if d2 >= sum_r * sum_r {
                    if *active {
                        *s = [0.0; 3];
                        *active = false;
                    }
                    continue;
                }
                // SAFETY: as above
                let (mj, matj) = unsafe { (*self.motion.get_unchecked(j), *self.material.get_unchecked(j)) };
                let model = &mrow[matj as usize];
                // 1 / d as d / d^2: the root and the division run side by side
                let inv_d2 = 1.0 / d2;
                let d = d2.sqrt();
                let nrm = if d > 0.0 { scale(dx, d * inv_d2) } else { [0.0, 0.0, 1.0] };
                let rel = Relative {
                    v: sub(me.v, mj.v),
                    w: add(me.wr, mj.wr),
                    v_pred: sub(me.vp, mj.vp),
                    w_pred: add(me.wpr, mj.wpr),
                };
                let (f, t) = pair_force(model, c, nrm, sum_r - d, &rel, s, dt);
                fi = add(fi, f);
                tpr = add(tpr, t);
                *active = true;
                let lj = j - i0;
                debug_assert!(lj < fo.len(), "partner beyond the next slab");
                fo[lj] = sub(fo[lj], f);
                to[lj] = add(to[lj], scale(t, rj));
            }
            let mut ti = add(to[li], scale(tpr, ri));
            // only the walls flagged near at the last rebuild (bit 63 stands for all walls
            // from the 64th on)
            let mut bits = self.wall_near[i];
            while bits != 0 {
                let k = bits.trailing_zeros() as usize;
                bits &= bits - 1;
                for w in if k < 63 { k..k + 1 } else { 63..nw } {
                    if w >= nw {
                        break;
                    }
                    let wall = &self.walls[w];
                    let s = &mut wsh[li * nw + w];
                    let (gap, nrm, vw) = wall.gap(xi);
                    if gap >= ri {
                        *s = [0.0; 3];
                        continue;
                    }
                    // the wall as a partner of infinite mass and zero radius
                    let rel = Relative { v: sub(me.v, vw), w: me.wr, v_pred: sub(me.vp, vw), w_pred: me.wpr };
                    let (f, t) = pair_force(&wall.model, wall.model.damping(self.mass[i]), nrm, ri - gap, &rel, s, dt);
                    fi = add(fi, f);
                    ti = add(ti, scale(t, ri));
                    wall_sum[w] = sub(wall_sum[w], f);
                }
            }
            fo[li] = fi;
            to[li] = ti;
            // a sum is finite only if every term is (a non-finite force propagates to it)
            check += fi[0] + fi[1] + fi[2] + ti[0] + ti[1] + ti[2];
        }
        (wall_sum, check.is_finite())
    }
}

/// A half kick of one particle by the force and torque (fixed motions stay zero).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn kick_one(v: &mut Vec3, w: &mut Vec3, f: Vec3, t: Vec3, h: f64, inv_m: f64, inv_i: f64, fixed_v: bool, fixed_w: bool) {
    *v = if fixed_v { [0.0; 3] } else { add(*v, scale(f, h * inv_m)) };
    *w = if fixed_w { [0.0; 3] } else { add(*w, scale(t, h * inv_i)) };
}

/// Relative motion of a contact pair: v_i - v_j and r_i w_i + r_j w_j, at the half step and
/// predicted at the full step.
struct Relative {
    v: Vec3,
    w: Vec3,
    v_pred: Vec3,
    w_pred: Vec3,
}

/// Force on particle i and torque about its centre (per unit radius) from one contact.
/// `c` the normal dashpot, `n` the unit normal from j to i, `delta` > 0 the overlap, `rel`
/// the relative motion, `s` the tangential spring (updated).
#[inline(always)]
fn pair_force(model: &ContactModel, c: f64, n: Vec3, delta: f64, rel: &Relative, s: &mut Vec3, dt: f64) -> (Vec3, Vec3) {
    // normal: spring plus dashpot; the dashpot may pull near the end of a contact (the linear
    // model whose restitution is exp(-pi zeta / sqrt(1 - zeta^2)))
    let vn_p = dot(rel.v_pred, n);
    let fn_s = model.k_normal * delta - c * vn_p;
    // relative velocity of the contact points, tangential part: at the half step (moves the
    // spring) and predicted at the full step (dashpot)
    let vn = dot(rel.v, n);
    let us = sub(sub(rel.v, scale(n, vn)), cross(rel.w, n));
    let us_p = sub(sub(rel.v_pred, scale(n, vn_p)), cross(rel.w_pred, n));
    // keep the spring in the current tangent plane, with its length: the part along n is
    // removed and the rest t (|t|^2 = |s|^2 - sn^2) stretched by 1 / sqrt(1 - y),
    // y = sn^2 / |s|^2. The normal turns little per step, so y is tiny and three terms of the
    // series are exact to rounding (the first dropped, 5 y^3 / 16, is < 4e-16 for y < 1e-5);
    // 1 / |s|^2 does not depend on n, so no division or root waits on the normal
    let len2 = dot(*s, *s);
    let inv_len2 = 1.0 / len2;
    let sn = dot(*s, n);
    if sn != 0.0 {
        let mut t = sub(*s, scale(n, sn));
        let y = sn * sn * inv_len2;
        if y < 1e-5 {
            t = scale(t, 1.0 + y * (0.5 + 0.375 * y));
        } else {
            let l2 = dot(t, t);
            if l2 > 0.0 {
                t = scale(t, (len2 / l2).sqrt());
            }
        }
        *s = t;
    }
    *s = add(*s, scale(us, dt));
    let ct = c * model.tangential_damping_ratio;
    let mut ft = sub(scale(*s, -model.k_tangential), scale(us_p, ct));
    let limit = model.friction * fn_s.max(0.0);
    let ft2 = dot(ft, ft);
    if ft2 > limit * limit {
        if ft2 > 0.0 {
            // limit / |ft| as limit |ft| / |ft|^2: the root and the division side by side
            ft = scale(ft, limit * ft2.sqrt() * (1.0 / ft2));
        }
        // the spring holds what the slipping contact transmits
        *s = scale(add(ft, scale(us_p, ct)), -1.0 / model.k_tangential);
    }
    let f = add(scale(n, fn_s), ft);
    // torque of the tangential force at the contact point x_i - r_i n, per unit r_i; the
    // partner's is the same per unit r_j
    let t = scale(cross(n, ft), -1.0);
    (f, t)
}


#[cfg(test)]
mod tests {
    use super::*;
    use crate::{ContactModel, Particles, Wall};

    /// Makes every third slab of the pair pass finish late (`pair_slabs_flow`).
    pub(super) static SLOW_SLABS: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

    fn same(a: &DemState, b: &DemState) -> bool {
        a.x == b.x && a.v == b.v && a.omega == b.omega && a.q == b.q && (a.time, a.step, a.rebuilds) == (b.time, b.step, b.rebuilds)
            && a.wall_points == b.wall_points && a.nl_start == b.nl_start && a.nl_j == b.nl_j && a.nl_shear == b.nl_shear
            && a.x_build == b.x_build && a.wall_shear == b.wall_shear && a.wall_near == b.wall_near && a.force == b.force
            && a.torque == b.torque && a.forces_valid == b.forces_valid
    }

    /// The state by plain clones of the fields, as a reference for `state_into`.
    fn cloned(s: &Simulation) -> DemState {
        let p = &s.particles;
        DemState {
            x: p.x.clone(),
            v: p.v.clone(),
            omega: p.omega.clone(),
            q: p.q.clone(),
            time: s.time,
            step: s.step,
            rebuilds: s.rebuilds,
            wall_points: s.walls.iter().map(|w| match &w.shape {
                WallShapeRef::Plane { point, .. } => *point,
                WallShapeRef::Cylinder { point, .. } => *point,
            }).collect(),
            nl_start: s.nl_start.iter().map(|&v| v as u64).collect(),
            nl_j: s.nl_j.clone(),
            nl_shear: s.nl_shear.clone(),
            x_build: s.x_build.clone(),
            wall_shear: s.wall_shear.clone(),
            wall_near: s.wall_near.clone(),
            force: s.force.clone(),
            torque: s.torque.clone(),
            forces_valid: s.forces_valid,
        }
    }

    #[test]
    fn a_state_written_over_an_older_one_is_the_fresh_state() {
        // the run keeps its good state by writing each check's state over the last one,
        // copying the neighbour list only when it was rebuilt since: over a stirred box whose
        // list is rebuilt between some checks and not between others, each written state equals
        // a freshly taken one field by field
        let r = 0.25e-3;
        let m = ContactModel::new(800.0, 800.0, 0.6, 0.8, 1.0).unwrap();
        let x = crate::prep::random_insert(crate::prep::Region::Box { lo: [0.0; 3], hi: [4e-3, 4e-3, 4e-3] }, &vec![r; 150], 0.0, 5, 1000).unwrap();
        let n = x.len();
        let p = Particles::new(x, vec![r; n], vec![7780.0; n]).unwrap();
        let walls = Wall::box_inside([0.0; 3], [4e-3, 4e-3, 4e-3], m).unwrap();
        let mut s = Simulation::new(p, vec![m], 1, walls, [0.0, 0.0, -9.81], m.contact_time(1e-7) / 30.0, 0.0).unwrap();
        for i in 0..n {
            s.particles.v[i] = [((i * 37) % 11) as f64 * 0.04 - 0.2, ((i * 13) % 7) as f64 * 0.06 - 0.18, ((i * 5) % 9) as f64 * 0.05 - 0.2];
        }
        let mut kept = s.state();
        assert!(same(&kept, &cloned(&s)));
        let (mut with_rebuild, mut without) = (0, 0);
        for _ in 0..40 {
            let before = s.rebuilds;
            s.run(5, 5, None).unwrap();
            if s.rebuilds == before {
                without += 1;
            } else {
                with_rebuild += 1;
            }
            s.state_into(&mut kept);
            assert!(same(&kept, &cloned(&s)), "step {}", s.step);
        }
        assert!(with_rebuild > 0 && without > 0, "{with_rebuild} checks after a rebuild, {without} without");
    }

    #[test]
    fn many_slabs_give_the_same_state_on_any_thread_count() {
        // a long row of touching, stirred spheres in x-slowest order, so that the list reaches
        // a few dozen particles and the pair pass has many slabs: every thread count runs the
        // odd slabs and the closing pass's pieces as their dependencies allow, in a different
        // interleaving each time (every third slab made to finish late), and each must give
        // the one-thread state bit for bit
        let r = 0.25e-3;
        let m = ContactModel::new(800.0, 800.0, 0.6, 0.8, 1.0).unwrap();
        let (nx, ny, nz) = (240, 3, 3);
        let a = 2.0 * r * 0.999;
        let mut x = Vec::new();
        for i in 0..nx {
            for j in 0..ny {
                for k in 0..nz {
                    x.push([r + i as f64 * a, r + j as f64 * a, r + k as f64 * a]);
                }
            }
        }
        let n = x.len();
        let hi = [2.0 * r + nx as f64 * a, 2.0 * r + ny as f64 * a, 4.0 * r + nz as f64 * a];
        let make = || {
            let p = Particles::new(x.clone(), vec![r; n], vec![7780.0; n]).unwrap();
            let walls = Wall::box_inside([0.0; 3], hi, m).unwrap();
            let mut s = Simulation::new(p, vec![m], 1, walls, [0.0, 0.0, -9.81], m.contact_time(1e-7) / 30.0, 0.0).unwrap();
            for i in 0..n {
                s.particles.v[i] = [((i * 37) % 11) as f64 * 0.004 - 0.02, ((i * 13) % 7) as f64 * 0.006 - 0.018, ((i * 5) % 9) as f64 * 0.005 - 0.02];
            }
            s
        };
        let run_with = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            pool.install(|| {
                let mut s = make();
                // checks every 7 steps: both the fused closing pass and the plain kick run
                s.run(60, 7, None).unwrap();
                (cloned(&s), n.div_ceil(s.slab), s.contact_counts().0)
            })
        };
        SLOW_SLABS.store(true, std::sync::atomic::Ordering::Relaxed);
        let (one, slabs, touching) = run_with(1);
        assert!(slabs >= 16, "{slabs} slabs: too few to test the schedule");
        assert!(touching > n, "{touching} touching pairs: too few to test anything");
        for t in [2, 3, 4, 7] {
            let (other, _, _) = run_with(t);
            assert!(same(&one, &other), "{t} threads differ from one");
        }
        SLOW_SLABS.store(false, std::sync::atomic::Ordering::Relaxed);
    }
}
