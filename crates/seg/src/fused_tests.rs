//! Tests of `fused`, beside it.

use super::*;
use crate::data::Graph;
use crate::layers::tests::{check_grads, rand_tensor};
use crate::layers::{Gat, GraphT, Mode};
use crate::params::Params;
use crate::rng::Rng;
use candle_core::{Device, Var};
use std::collections::BTreeSet;

/// `n` nodes, each with a self loop and up to `k` in-edges from random nodes.
fn random_graph(n: usize, k: usize, seed: u64) -> Graph {
    let mut rng = Rng::new(seed);
    let mut pairs = BTreeSet::new();
    for i in 0..n as u32 {
        pairs.insert((i, i));
        for _ in 0..rng.below(k + 1) {
            pairs.insert((i, rng.below(n) as u32));
        }
    }
    Graph {
        path: "random".into(),
        pos: vec![[0.0; 3]; n],
        src: pairs.iter().map(|p| p.1).collect(),
        dst: pairs.iter().map(|p| p.0).collect(),
        faces: vec![],
        labels: vec![],
    }
}

fn sharpen(p: &Params) {
    for (k, v) in &p.vars {
        if k.contains("att") {
            v.set(&(v.as_tensor() * 3.0).unwrap()).unwrap();
        }
    }
}

fn values(t: &Tensor) -> Vec<f64> {
    t.flatten_all().unwrap().to_dtype(DType::F64).unwrap().to_vec1().unwrap()
}

#[test]
fn csr_orders_edges_both_ways() {
    let c = Csr::new(3, &[1, 2, 0, 2, 1], &[0, 0, 1, 1, 2]).unwrap();
    assert_eq!(c.rowptr, vec![0, 2, 4, 5]);
    assert_eq!(c.colptr, vec![0, 1, 3, 5]);
    assert_eq!(c.by_src, vec![2, 0, 4, 1, 3]);
    assert!(Csr::new(3, &[0, 1], &[1, 0]).is_err());
    assert!(Csr::new(2, &[0, 2], &[0, 1]).is_err());
}

/// Fused and stock paths of a layer agree, forward and every gradient (dropout on, more
/// than one node block, nodes without out-edges).
#[test]
fn fused_layer_equals_the_stock_ops() {
    let g = random_graph(3 * BLOCK + 17, 5, 1);
    let gt = GraphT::new(&g, DType::F64, &Device::Cpu).unwrap();
    let mut p = Params::new(2, DType::F64, Device::Cpu);
    let l = Gat::new(&mut p, "g", 5, 3, 4, 0.3).unwrap();
    sharpen(&p);
    let mut rng = Rng::new(4);
    let x = Var::from_tensor(&rand_tensor(&mut rng, (g.nodes(), 5))).unwrap();
    let r = rand_tensor(&mut rng, (g.nodes(), 12));
    let run = |fused: bool| {
        let mut mode = Mode { train: true, rng: Rng::new(7) };
        let h = if fused {
            l.forward(x.as_tensor(), &gt, &mut mode)
        } else {
            l.forward_stock(x.as_tensor(), &gt, &mut mode)
        };
        let h = h.unwrap();
        let grads = (&h * &r).unwrap().sum_all().unwrap().backward().unwrap();
        let mut out = vec![("out".to_string(), values(&h))];
        out.push(("x".into(), values(grads.get(&x).unwrap())));
        for (k, v) in &p.vars {
            out.push((k.clone(), values(grads.get(v).unwrap_or_else(|| panic!("{k}: no gradient")))));
        }
        out
    };
    let (a, b) = (run(true), run(false));
    for ((name, u), (_, v)) in a.iter().zip(&b) {
        let scale = v.iter().fold(0f64, |m, x| m.max(x.abs())).max(1e-12);
        let err = u.iter().zip(v).fold(0f64, |m, (x, y)| m.max((x - y).abs()));
        assert!(err <= 1e-12 * scale, "{name}: fused and stock differ by {err} (scale {scale})");
    }
}

/// Central differences through two fused layers (dropout included: the same mask every
/// call) match the custom ops' backward, for every weight and the input.
#[test]
fn fused_gat_matches_finite_differences() {
    let g = random_graph(12, 4, 3);
    let gt = GraphT::new(&g, DType::F64, &Device::Cpu).unwrap();
    let mut p = Params::new(5, DType::F64, Device::Cpu);
    let l1 = Gat::new(&mut p, "g1", 4, 3, 2, 0.3).unwrap();
    let l2 = Gat::new(&mut p, "g2", 6, 2, 2, 0.0).unwrap();
    sharpen(&p);
    let mut rng = Rng::new(9);
    let x = Var::from_tensor(&rand_tensor(&mut rng, (12, 4))).unwrap();
    let r = rand_tensor(&mut rng, (12, 4));
    let mut vars: Vec<(String, Var)> = p.vars.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
    vars.push(("x".into(), x.clone()));
    let loss = || {
        let mut mode = Mode { train: true, rng: Rng::new(11) };
        let h = l1.forward(x.as_tensor(), &gt, &mut mode).unwrap();
        let h = l2.forward(&h, &gt, &mut mode).unwrap();
        (h * &r).unwrap().sum_all().unwrap()
    };
    let t = std::time::Instant::now();
    check_grads(&vars, &loss);
    assert!(t.elapsed().as_secs_f64() < 1.0, "gradient check took {:?}", t.elapsed());
    // Each node's attention sums to one over its incoming edges.
    let a = values(&l1.attention(x.as_tensor(), &gt).unwrap());
    for i in 0..12 {
        for k in 0..3 {
            let s: f64 = (gt.csr.rowptr[i]..gt.csr.rowptr[i + 1]).map(|e| a[e * 3 + k]).sum();
            assert!((s - 1.0).abs() < 1e-12);
        }
    }
}

/// The ops give the same bits, forward and backward, on 1 and on 3 threads.
#[test]
fn fused_ops_do_not_depend_on_the_thread_count() {
    let g = random_graph(5 * BLOCK + 3, 6, 8);
    let gt = GraphT::new(&g, DType::F32, &Device::Cpu).unwrap();
    let n = g.nodes();
    let mut rng = Rng::new(5);
    let f32t = |rng: &mut Rng, s| rand_tensor(rng, s).to_dtype(DType::F32).unwrap();
    let a = Var::from_tensor(&(f32t(&mut rng, (n, 8)) * 4.0).unwrap()).unwrap();
    let hx = Var::from_tensor(&f32t(&mut rng, (n, 32))).unwrap();
    let bias = Var::from_tensor(&f32t(&mut rng, (1, 32)).flatten_all().unwrap()).unwrap();
    let r = f32t(&mut rng, (n, 32));
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| {
            let alpha = seg_softmax(a.as_tensor(), &gt.csr, 4).unwrap();
            let y = bias_elu(&aggregate(&alpha, hx.as_tensor(), &gt.csr, 4).unwrap(), bias.as_tensor()).unwrap();
            let grads = (&y * &r).unwrap().sum_all().unwrap().backward().unwrap();
            let bits = |t: &Tensor| -> Vec<u32> {
                t.flatten_all().unwrap().to_vec1::<f32>().unwrap().iter().map(|v| v.to_bits()).collect()
            };
            [bits(&y), bits(grads.get(&a).unwrap()), bits(grads.get(&hx).unwrap()), bits(grads.get(&bias).unwrap())]
        })
    };
    assert_eq!(run(1), run(3));
}
