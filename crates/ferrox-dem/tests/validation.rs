//! Analytic checks of the DEM engine (fast versions; docs/validation.md has the full figures).

use ferrox_core::vec3::{norm, sub, Vec3};
use ferrox_dem::{ContactModel, Particles, Simulation, Wall};

const R: f64 = 0.25e-3; // 0.5 mm steel ball
const RHO: f64 = 7780.0;

fn model(e: f64, mu: f64) -> ContactModel {
    ContactModel::new(800.0, 800.0, e, mu, 1.0).unwrap()
}

fn sim(x: Vec<Vec3>, m: ContactModel, walls: Vec<Wall>, g: Vec3, dt: f64) -> Simulation {
    let n = x.len();
    let p = Particles::new(x, vec![R; n], vec![RHO; n]).unwrap();
    Simulation::new(p, vec![m], 1, walls, g, dt, 0.0).unwrap()
}

fn mass() -> f64 {
    RHO * 4.0 / 3.0 * std::f64::consts::PI * R.powi(3)
}

/// Head-on collision of two equal spheres: returns (e measured, contact time measured).
fn head_on(e: f64, steps_per_contact: f64) -> (f64, f64, f64) {
    let m = model(e, 0.5);
    let tc = m.contact_time(0.5 * mass());
    let dt = tc / steps_per_contact;
    let v0 = 0.1;
    let mut s = sim(vec![[-R - 1e-6, 0.0, 0.0], [R + 1e-6, 0.0, 0.0]], m, vec![], [0.0; 3], dt);
    s.particles.v[0] = [v0, 0.0, 0.0];
    s.particles.v[1] = [-v0, 0.0, 0.0];
    let mut t_in = None;
    let mut t_out = None;
    for _ in 0..(20.0 * steps_per_contact) as usize {
        s.run(1, 1, None).unwrap();
        let d = norm(sub(s.particles.x[1], s.particles.x[0]));
        let touching = d < 2.0 * R;
        if touching && t_in.is_none() {
            t_in = Some(s.time);
        }
        if !touching && t_in.is_some() && t_out.is_none() {
            t_out = Some(s.time);
        }
    }
    let e_meas = (s.particles.v[1][0] - s.particles.v[0][0]) / (2.0 * v0);
    (e_meas, t_out.unwrap() - t_in.unwrap(), tc)
}

#[test]
fn head_on_collision_returns_restitution_and_contact_time() {
    for e in [0.3, 0.6, 0.9] {
        let (em, tcm, tc) = head_on(e, 100.0);
        // 1 % on e (the bound); contact time to within one step either side (2 %)
        assert!((em - e).abs() < 0.01 * e, "e {e}: measured {em}");
        assert!((tcm - tc).abs() < 0.02 * tc, "e {e}: contact time {tcm} vs {tc}");
    }
}

#[test]
fn bounce_heights_follow_e_squared() {
    // a ball dropped on a floor: apex heights h_k = r + e^(2k) (h0 - r)
    let e = 0.6;
    let m = model(e, 0.0);
    let h0 = 2.0e-3;
    let dt = m.contact_time(mass()) / 100.0;
    let floor = Wall::plane([0.0; 3], [0.0, 0.0, 1.0], [0.0; 3], m).unwrap();
    let mut s = sim(vec![[0.0, 0.0, h0]], m, vec![floor], [0.0, 0.0, -9.81], dt);
    let mut apexes = Vec::new();
    let mut prev_vz = 0.0;
    while apexes.len() < 3 && s.time < 0.2 {
        s.run(1, 1, None).unwrap();
        let vz = s.particles.v[0][2];
        if prev_vz > 0.0 && vz <= 0.0 {
            apexes.push(s.particles.x[0][2]);
        }
        prev_vz = vz;
    }
    assert_eq!(apexes.len(), 3);
    for (k, h) in apexes.iter().enumerate() {
        let want = R + e.powi(2 * (k as i32 + 1)) * (h0 - R);
        // gravity acting during the 80 us contacts shifts each rebound by O(g t_c / v) ~ 0.5 %
        assert!(((h - R) - (want - R)).abs() < 0.02 * (want - R), "bounce {}: {h} vs {want}", k + 1);
    }
}

#[test]
fn sliding_sphere_rolls_at_five_sevenths() {
    let m = model(0.6, 0.3);
    let dt = m.contact_time(mass()) / 50.0;
    let floor = Wall::plane([0.0; 3], [0.0, 0.0, 1.0], [0.0; 3], m).unwrap();
    let g = 9.81;
    // resting on the floor at its equilibrium overlap
    let z = R - mass() * g / 800.0;
    let mut s = sim(vec![[0.0, 0.0, z]], m, vec![floor], [0.0, 0.0, -g], dt);
    let u0 = 0.05;
    s.particles.v[0] = [u0, 0.0, 0.0];
    // slip stops after u0 * 2 / (7 mu g) = 4.9 ms; run 3x that
    let t_end = 3.0 * 2.0 * u0 / (7.0 * 0.3 * g);
    s.run((t_end / dt) as u64, 100, None).unwrap();
    let u = s.particles.v[0][0];
    let w = s.particles.omega[0][1];
    assert!((u - 5.0 / 7.0 * u0).abs() < 0.005 * u0, "u {u} vs {}", 5.0 / 7.0 * u0);
    // rolling without slip: u = w r
    assert!((u - w * R).abs() < 0.005 * u0, "u {u} w r {}", w * R);
}

#[test]
fn block_on_incline_slides_above_tan_theta_equal_mu() {
    // a sphere with rotation held is a sliding block; tilt gravity instead of the plane
    let mu = 0.5;
    let m = model(0.6, mu);
    let dt = m.contact_time(mass()) / 50.0;
    let g = 9.81;
    // returns (displacement after 20 ms, velocity gained between 10 and 20 ms, final velocity)
    let run = |theta: f64| -> (f64, f64, f64) {
        let floor = Wall::plane([0.0; 3], [0.0, 0.0, 1.0], [0.0; 3], m).unwrap();
        let z = R - mass() * g * theta.cos() / 800.0;
        let mut s = sim(vec![[0.0, 0.0, z]], m, vec![floor], [g * theta.sin(), 0.0, -g * theta.cos()], dt);
        s.particles.fixed_rotation[0] = true;
        let half = (0.01 / dt) as u64;
        s.run(half, 100, None).unwrap();
        let v1 = s.particles.v[0][0];
        s.run(half, 100, None).unwrap();
        (s.particles.x[0][0], (s.particles.v[0][0] - v1) / (half as f64 * dt), s.particles.v[0][0])
    };
    let crit = mu.atan();
    let (below, _, v_below) = run(crit - 0.02);
    let (above, accel, _) = run(crit + 0.02);
    // below: at rest, held by the tangential spring. The load is switched on at t = 0, and the
    // spring's first overshoot passes the Coulomb limit, so it slips 18 nm before it sticks;
    // above the critical angle it slides 46 um in the same 20 ms.
    assert!(below.abs() < 1e-7 && v_below.abs() < 1e-12, "below the critical angle: slid {below} m, v {v_below} m/s");
    assert!(above > 4e-5, "above the critical angle: slid only {above} m");
    // above: slides with a = g (sin - mu cos) (1 %; the first ~40 us, while the tangential
    // spring loads up to the Coulomb limit, only add a constant velocity)
    let th = crit + 0.02;
    let a = g * (th.sin() - mu * th.cos());
    assert!((accel - a).abs() < 0.01 * a, "acceleration {accel} m/s^2, want {a}");
}

#[test]
fn elastic_frictionless_energy_is_conserved() {
    // e = 1, mu = 0: eight balls rattling in a box under gravity, 1e5 steps. Velocity Verlet
    // is symplectic, so the energy does not drift in free flight or within a contact; what
    // remains is an O(dt^3) error each time a contact opens or closes (the spring force has a
    // kink at zero overlap). docs/validation.md tabulates the drift against steps per contact
    // (7.7e-5 at 50, 6.5e-6 at 100, 7.7e-7 at 400, 6e-8 at 800); this check runs at 800.
    let m = model(1.0, 0.0);
    let dt = m.contact_time(0.5 * mass()) / 800.0;
    let walls = Wall::box_inside([0.0; 3], [2e-3, 2e-3, 2e-3], m).unwrap();
    let mut x = Vec::new();
    for k in 0..8 {
        x.push([0.4e-3 + 0.6e-3 * (k % 2) as f64 + 0.1e-3 * k as f64 / 8.0, 0.4e-3 + 0.6e-3 * ((k / 2) % 2) as f64, 0.5e-3 + 0.7e-3 * (k / 4) as f64]);
    }
    let mut s = sim(x, m, walls, [0.0, 0.0, -9.81], dt);
    for i in 0..8 {
        s.particles.v[i] = [0.05 * ((i * 7) % 5) as f64 - 0.1, 0.03 * ((i * 3) % 4) as f64 - 0.05, 0.02 * i as f64 - 0.07];
    }
    let energy = |s: &Simulation| s.kinetic_energy() + s.gravity_energy() + s.elastic_energy();
    assert_eq!(s.contact_counts(), (0, 0));
    let e0 = energy(&s);
    s.run(100_000, 1000, None).unwrap();
    // compare at an instant with no open contact (inside one the energy oscillates by
    // (omega dt)^2 / 8 of the contact's energy, which is not drift)
    let mut extra = 0;
    while s.contact_counts() != (0, 0) && extra < 20_000 {
        s.run(1, 1, None).unwrap();
        extra += 1;
    }
    assert_eq!(s.contact_counts(), (0, 0));
    let e1 = energy(&s);
    let drift = (e1 - e0).abs() / e0.abs();
    assert!(drift < 1e-6, "energy drift {drift:.3e}");
}

/// 1500 balls inserted at random (seed) in an 8 mm box with walls and gravity, stirred so that
/// many pairs collide: three blocks of the pair pass (blocks hold at least 512), so pairs
/// within a block and across blocks (slots and the gather) are both exercised. Returns the
/// positions and a maker of fresh simulations.
fn stirred_box(seed: u64) -> (Vec<Vec3>, impl Fn() -> Simulation) {
    let m = model(0.6, 0.8);
    let dt = m.contact_time(0.5 * mass()) / 30.0;
    let x = ferrox_dem::prep::random_insert(ferrox_dem::prep::Region::Box { lo: [0.0; 3], hi: [8e-3, 8e-3, 8e-3] }, &vec![R; 1500], 0.0, seed, 1000).unwrap();
    let x2 = x.clone();
    let make = move || {
        let walls = Wall::box_inside([0.0; 3], [8e-3, 8e-3, 8e-3], m).unwrap();
        let mut s = sim(x2.clone(), m, walls, [0.0, 0.0, -9.81], dt);
        for i in 0..s.particles.len() {
            s.particles.v[i] = [((i * 37) % 11) as f64 * 0.04 - 0.2, ((i * 13) % 7) as f64 * 0.06 - 0.18, ((i * 5) % 9) as f64 * 0.05 - 0.2];
        }
        s
    };
    (x, make)
}

#[test]
fn newton_third_law_and_thread_count_independence() {
    let (big, make) = stirred_box(7);
    let m = model(0.6, 0.8);
    let dt = m.contact_time(0.5 * mass()) / 30.0;
    let run_with = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| {
            let mut s = make();
            let mut touching = 0;
            for _ in 0..30 {
                s.run(100, 100, None).unwrap();
                touching += s.contact_counts().0;
            }
            (s.particles.x.clone(), touching)
        })
    };
    let a = run_with(1);
    let b = run_with(2);
    let c = run_with(3);
    eprintln!("pair contacts summed over 30 samples: {}", a.1);
    assert!(a.1 > 300, "too few contacts to test anything: {}", a.1);
    assert!(a == b && b == c, "results depend on the thread count");
    // without walls and gravity the total momentum stays what it was: pairs across blocks
    // (through the slots) as well as within
    let mut s = {
        let n = big.len();
        let p = Particles::new(big.clone(), vec![R; n], vec![RHO; n]).unwrap();
        let mut s = Simulation::new(p, vec![m], 1, vec![], [0.0; 3], dt, 0.0).unwrap();
        for i in 0..n {
            s.particles.v[i] = [((i * 37) % 11) as f64 * 0.04 - 0.2, ((i * 13) % 7) as f64 * 0.06 - 0.18, ((i * 5) % 9) as f64 * 0.05 - 0.2];
        }
        s
    };
    let mom = |s: &Simulation| -> Vec3 {
        let mut p = [0.0; 3];
        for i in 0..s.particles.len() {
            for d in 0..3 {
                p[d] += s.particles.mass[i] * s.particles.v[i][d];
            }
        }
        p
    };
    let p0 = mom(&s);
    let mut touching = 0;
    for _ in 0..20 {
        s.run(100, 100, None).unwrap();
        touching += s.contact_counts().0;
    }
    assert!(touching > 300, "too few contacts to test anything: {touching}");
    let p1 = mom(&s);
    let scale_p = s.particles.len() as f64 * mass() * 0.2;
    assert!(norm(sub(p1, p0)) < 1e-13 * scale_p, "momentum changed by {:?}", sub(p1, p0));
}

#[test]
fn fused_closing_pass_gives_the_step_by_step_run_bit_for_bit() {
    // `run` joins a step's gather and closing half kick with the next step's kick-drift
    // wherever the state is not looked at between them (here 99 of every 100 steps); a check
    // after every step (check_every = 1) never fuses. The two must do the same arithmetic.
    let (_, make) = stirred_box(11);
    let (mut fused, mut stepped) = (make(), make());
    let mut touching = 0;
    for _ in 0..6 {
        fused.run(60, 100, None).unwrap();
        stepped.run(60, 1, None).unwrap();
        touching += fused.contact_counts().0;
    }
    let (a, b) = (fused.state(), stepped.state());
    assert!(touching > 150, "too few contacts to test anything: {touching}");
    assert!(a.x == b.x && a.v == b.v && a.omega == b.omega && a.q == b.q, "fused and step-by-step runs differ");
    assert!(a.nl_shear == b.nl_shear && a.wall_shear == b.wall_shear && a.force == b.force && a.torque == b.torque);
    assert_eq!((a.step, a.rebuilds), (b.step, b.rebuilds));
}
