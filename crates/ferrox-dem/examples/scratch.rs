use ferrox_core::vec3::{norm, sub};
use ferrox_dem::{ContactModel, Particles, Simulation};
fn main() {
    let r = 0.25e-3; let rho = 7780.0;
    let mass = rho * 4.0 / 3.0 * std::f64::consts::PI * r * r * r;
    for e in [0.6] {
        for spc in [5.0, 10.0, 14.0, 20.0, 50.0, 100.0, 1000.0] {
            let m = ContactModel::new(800.0, 800.0, e, 0.8, 1.0).unwrap();
            let tc = m.contact_time(0.5 * mass);
            let dt = if spc == 14.0 { 4e-6 } else { tc / spc };
            let v0 = 0.1;
            let p = Particles::new(vec![[-r - 1e-7, 0.0, 0.0], [r + 1e-7, 0.0, 0.0]], vec![r; 2], vec![rho; 2]).unwrap();
            let mut s = Simulation::new(p, vec![m], 1, vec![], [0.0; 3], dt, 0.0).unwrap();
            s.particles.v[0] = [v0, 0.0, 0.0];
            s.particles.v[1] = [-v0, 0.0, 0.0];
            let (mut tin, mut tout) = (None, None);
            for _ in 0..(10.0 * tc / dt) as usize {
                s.run(1, 1, None).unwrap();
                let d = norm(sub(s.particles.x[1], s.particles.x[0]));
                if d < 2.0 * r && tin.is_none() { tin = Some(s.time); }
                if d >= 2.0 * r && tin.is_some() && tout.is_none() { tout = Some(s.time); }
            }
            let em = (s.particles.v[1][0] - s.particles.v[0][0]) / (2.0 * v0);
            println!("e {e} steps/contact {:.1}: e_meas {:.5} ({:+.2}%), tc_meas/tc {:.4} (tc {:.3e})", tc / dt, em, 100.0 * (em - e) / e, (tout.unwrap() - tin.unwrap()) / tc, tc);
        }
    }
}
