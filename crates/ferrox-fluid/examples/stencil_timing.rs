//! Times `Stencils::rebuild` (neighbour filter and quadratic fits, candidates cached) on a
//! jittered cubic lattice of about 200,000 particles at R = 3.1 spacings, the 0.5 mm dome's
//! fluid size: `cargo run --release -p ferrox-fluid --example stencil_timing [side] [reps]`.
use ferrox_fluid::stencil::{NeighbourCache, Stencils};
use std::time::Instant;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let side: usize = args.get(1).map_or(58, |s| s.parse().expect("side: an integer"));
    let reps: usize = args.get(2).map_or(7, |s| s.parse().expect("reps: an integer"));
    let h = 5e-4;
    // a fixed pseudo-random jitter of 5 % of the spacing (a splitmix64 stream)
    let mut state = 0x9E37_79B9_7F4A_7C15u64;
    let mut rnd = || {
        state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64 - 0.5
    };
    let mut x = Vec::with_capacity(side * side * side);
    for i in 0..side {
        for j in 0..side {
            for k in 0..side {
                x.push([(i as f64 + 0.05 * rnd()) * h, (j as f64 + 0.05 * rnd()) * h, (k as f64 + 0.05 * rnd()) * h]);
            }
        }
    }
    let needs = vec![true; x.len()];
    let radius = 3.1 * h;
    let mut cache = NeighbourCache::new(0.1);
    let (mut st, _) = Stencils::build(&x, &needs, radius, h);
    st.rebuild(&x, &needs, radius, h, &mut cache);
    let mut times = Vec::new();
    let mut check = 0.0;
    for _ in 0..reps {
        let t = Instant::now();
        st.rebuild(&x, &needs, radius, h, &mut cache);
        times.push(t.elapsed().as_secs_f64());
        check = st.lap.iter().map(|v| v.abs()).sum::<f64>();
    }
    times.sort_by(f64::total_cmp);
    println!("{} particles, {} neighbour entries, rebuild median {:.4} s (min {:.4}), sum |lap| {:.12e}", x.len(), st.nbr.len(), times[reps / 2], times[0], check);
}
