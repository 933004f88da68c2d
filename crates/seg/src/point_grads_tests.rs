//! Both point networks' backward passes against central differences, in f64, at widths
//! small enough to perturb every variable (and the input features) one at a time.

use super::layers::tests::{check_grads, rand_tensor};
use super::layers::Mode;
use super::params::Params;
use super::pointmlp::{PointMlp, PointMlpConfig, PointMlpStage};
use super::pointnet2::{PointNet2, PointNet2Config, SetAbstraction};
use super::rng::Rng;
use candle_core::{DType, Device, Tensor, Var};

fn cloud(n: usize) -> Vec<[f32; 3]> {
    let mut rng = Rng::new(21);
    (0..n).map(|_| [0, 1, 2].map(|_| rng.uniform() as f32)).collect()
}

/// Perturbs `p`'s variables (gains and biases away from 1 and 0, so their gradients are
/// not a special case), then checks `sum(scores * R)` against central differences in every
/// variable and in the input features of a 16-point cloud.
fn check_network(p: &Params, scores: &dyn Fn(&Tensor, &[[f32; 3]]) -> Tensor) {
    let mut rng = Rng::new(23);
    for v in p.vars.values() {
        let t = rand_tensor(&mut rng, (1, v.elem_count())).reshape(v.shape()).unwrap();
        v.set(&(v.as_tensor() + (t * 0.3).unwrap()).unwrap()).unwrap();
    }
    let pos = cloud(16);
    let x = Var::from_tensor(&rand_tensor(&mut Rng::new(22), (pos.len(), 3))).unwrap();
    let mut vars: Vec<(String, Var)> = p.vars.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
    vars.push(("x".into(), x.clone()));
    let r = rand_tensor(&mut Rng::new(25), (pos.len(), 2));
    check_grads(&vars, &|| (scores(x.as_tensor(), &pos) * &r).unwrap().sum_all().unwrap());
}

#[test]
fn pointnet2_matches_finite_differences() {
    let sa = |centres, radius, neighbours, widths: Vec<usize>| SetAbstraction { centres, radius, neighbours, widths };
    let cfg = PointNet2Config {
        levels: vec![sa(8, 0.6, 4, vec![3]), sa(3, 1.0, 3, vec![3])],
        global: vec![3],
        propagate: vec![vec![3], vec![3], vec![2]],
        head: 3,
        dropout: 0.0,
    };
    let mut p = Params::new(24, DType::F64, Device::Cpu);
    let net = PointNet2::new(&mut p, &cfg, 3, 2).unwrap();
    check_network(&p, &|x, pos| net.vertex_scores(x, pos, &mut Mode::eval()).unwrap());
}

#[test]
fn pointmlp_matches_finite_differences() {
    let st = |centres, neighbours, width| PointMlpStage { centres, neighbours, width, pre_blocks: 1, pos_blocks: 1 };
    let cfg = PointMlpConfig {
        embed: 3,
        stages: vec![st(8, 4, 4), st(3, 3, 4)],
        res_expansion: 0.5,
        decoder: vec![3, 3],
        decoder_blocks: 1,
        global: 2,
        head: 3,
        dropout: 0.0,
    };
    let mut p = Params::new(26, DType::F64, Device::Cpu);
    let net = PointMlp::new(&mut p, &cfg, 3, 2).unwrap();
    check_network(&p, &|x, pos| net.vertex_scores(x, pos, &mut Mode::eval()).unwrap());
}
