use ferrox_dem::{ContactModel, Particles, Simulation, Wall};
fn main() {
    let r = 0.25e-3; let rho = 7780.0;
    let n = 10000;
    let side = (n as f64 / 20.0).sqrt() * 2.0 * r;
    let vol = n as f64 * 4.0 / 3.0 * std::f64::consts::PI * r * r * r / 0.25;
    let h = vol / side / side;
    let x = ferrox_dem::prep::random_insert(ferrox_dem::prep::Region::Box { lo: [0.0; 3], hi: [side, side, h] }, &vec![r; n], 0.0, 1, 10000).unwrap();
    let m = ContactModel::new(800.0, 800.0, 0.6, 0.8, 1.0).unwrap();
    let p = Particles::new(x, vec![r; n], vec![rho; n]).unwrap();
    let walls = Wall::box_inside([0.0; 3], [side, side, 4.0 * h], m).unwrap();
    let mut s = Simulation::new(p, vec![m], 1, walls, [0.0, 0.0, -9.81], 4e-6, 0.0).unwrap();
    let t = std::time::Instant::now();
    s.run(2000, 100, None).unwrap();
    let el = t.elapsed().as_secs_f64();
    println!("{:.3} s, {:.2} M ps/s, rebuilds {}, contacts {:?}", el, n as f64 * 2000.0 / el / 1e6, s.rebuilds, s.contact_counts());
}
