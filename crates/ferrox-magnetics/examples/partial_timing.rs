//! The partial-cell product on a layer shaped like the dome's voxels: an 80 mm disc of 2 mm
//! voxels, two full layers under a half-full top layer, the round rim cut to the circle.
//! Prints the element counts, near pairs, setup time and the median product time against the
//! dense blocks' product it replaces.
//!
//!     cargo run --release -p ferrox-magnetics --example partial_timing
use ferrox_magnetics::partial::{PartialCellFft, PartialOptions};
use ferrox_magnetics::{Elements, Shape};
use std::time::Instant;

fn main() {
    let h: f64 = 2e-3;
    let radius: f64 = 0.04;
    let (mut fc, mut pc, mut ps) = (Vec::new(), Vec::new(), Vec::new());
    let n = (radius / h).ceil() as i64;
    for k in 0..3 {
        for j in -n..n {
            for i in -n..n {
                let (x0, y0) = (i as f64 * h, j as f64 * h);
                // the part of the cell inside the circle, as a box (its bounding box)
                let inside = |x: f64, y: f64| x * x + y * y < radius * radius;
                let corners = [(x0, y0), (x0 + h, y0), (x0, y0 + h), (x0 + h, y0 + h)];
                let nin = corners.iter().filter(|&&(x, y)| inside(x, y)).count();
                if nin == 0 {
                    continue;
                }
                let top = k == 2;
                if nin == 4 && !top {
                    fc.push([x0 + h / 2.0, y0 + h / 2.0, k as f64 * h + h / 2.0]);
                    continue;
                }
                let mut size = [h, h, if top { h / 2.0 } else { h }];
                let mut c = [x0 + h / 2.0, y0 + h / 2.0, k as f64 * h + size[2] / 2.0];
                if nin < 4 {
                    // shrink towards the centre of the disc
                    size[0] = h * 0.6;
                    size[1] = h * 0.7;
                    c[0] = if x0 < 0.0 { x0 + h - size[0] / 2.0 } else { x0 + size[0] / 2.0 };
                    c[1] = if y0 < 0.0 { y0 + h - size[1] / 2.0 } else { y0 + size[1] / 2.0 };
                }
                pc.push(c);
                ps.push(size);
            }
        }
    }
    let mut el = Elements::default();
    el.add_set("voxels", &fc, &vec![[h; 3]; fc.len()], &vec![0.5; fc.len()], Shape::Cuboid).unwrap();
    el.add_set("partial voxels", &pc, &ps, &vec![0.3; pc.len()], Shape::Cuboid).unwrap();
    println!("{} full voxels, {} partial", fc.len(), pc.len());
    let m: Vec<[f64; 3]> = (0..el.len()).map(|i| [(i % 3) as f64, 1.0, 2.0]).collect();
    for o in [PartialOptions { stencil: 7, near: 6.0 }, PartialOptions::default()] {
        let t = Instant::now();
        let p = PartialCellFft::new(&el, &el.bodies[0], &el.bodies[1], &o).unwrap();
        let setup = t.elapsed().as_secs_f64();
        let mut ts = Vec::new();
        for _ in 0..7 {
            let mut hh = vec![[0.0; 3]; el.len()];
            let t = Instant::now();
            p.add_apply(&m, &mut hh);
            ts.push(t.elapsed().as_secs_f64());
        }
        ts.sort_by(f64::total_cmp);
        println!("{o:?}: near pairs {} ({:.0} per partial box), grid {} nodes, setup {:.3} s, product {:.2} ms", p.near_pairs(), p.near_pairs() as f64 / pc.len() as f64, p.grid_nodes(), setup, ts[3] * 1e3);
    }
    let np = pc.len();
    let dense = 9 * (np * np + 2 * np * fc.len());
    println!("dense blocks it replaces: {dense} entries ({:.0} MB)", dense as f64 * 8e-6);
}
