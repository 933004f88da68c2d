//! Each op against a brute-force reference, on random clouds and on a regular lattice
//! (where many distances tie, so the tie rules are what is tested).

use super::*;
use crate::rng::Rng;

fn cloud(n: usize, seed: u64) -> Vec<[f32; 3]> {
    let mut rng = Rng::new(seed);
    (0..n).map(|_| [0, 1, 2].map(|_| rng.range(0.0, 1.0) as f32)).collect()
}

/// A 6 x 5 x 4 lattice of spacing 0.1, shuffled so index order is not lattice order.
fn lattice() -> Vec<[f32; 3]> {
    let mut p = Vec::new();
    for x in 0..6 {
        for y in 0..5 {
            for z in 0..4 {
                p.push([x as f32 * 0.1, y as f32 * 0.1, z as f32 * 0.1]);
            }
        }
    }
    Rng::new(4).shuffle(&mut p);
    p
}

fn fps_reference(pos: &[[f32; 3]], m: usize) -> Vec<u32> {
    let n = pos.len() as f64;
    let mean = [0, 1, 2].map(|k| pos.iter().map(|p| p[k] as f64 / n).sum::<f64>() as f32);
    let from_mean: Vec<f64> = pos.iter().map(|p| dist2(p, &mean)).collect();
    let start = (0..pos.len()).fold(0, |b, i| if from_mean[i] > from_mean[b] { i } else { b });
    let mut taken = vec![start as u32];
    while taken.len() < m.min(pos.len()) {
        let far = |i: usize| taken.iter().map(|&t| dist2(&pos[i], &pos[t as usize])).fold(f64::INFINITY, f64::min);
        let mut best = 0;
        for i in 0..pos.len() {
            if far(i) > far(best) {
                best = i;
            }
        }
        taken.push(best as u32);
    }
    taken
}

fn ball_reference(pos: &[[f32; 3]], c: &[f32; 3], r: f64, k: usize) -> Vec<u32> {
    let mut v: Vec<u32> =
        knn_reference(pos, c, pos.len()).into_iter().filter(|&i| dist2(&pos[i as usize], c) < r * r).take(k).collect();
    let nearest = v[0];
    v.resize(k, nearest);
    v
}

fn knn_reference(pos: &[[f32; 3]], q: &[f32; 3], k: usize) -> Vec<u32> {
    let mut v: Vec<(f64, u32)> = (0..pos.len() as u32).map(|i| (dist2(&pos[i as usize], q), i)).collect();
    v.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    v[..k].iter().map(|x| x.1).collect()
}

#[test]
fn farthest_points_match_the_reference() {
    for pos in [cloud(300, 1), lattice(), cloud(7, 2)] {
        for m in [1, 5, 40, 400] {
            assert_eq!(farthest_points(&pos, m), fps_reference(&pos, m), "m = {m}");
        }
    }
    assert!(farthest_points(&[], 3).is_empty());
    // Relabelling the points relabels the picks.
    let pos = cloud(200, 12);
    let perm = permutation(pos.len(), 13);
    let moved: Vec<[f32; 3]> = perm.iter().map(|&i| pos[i]).collect();
    let back: Vec<u32> = farthest_points(&moved, 30).iter().map(|&j| perm[j as usize] as u32).collect();
    assert_eq!(back, farthest_points(&pos, 30));
    // The picks are distinct until every point is taken.
    let f = farthest_points(&cloud(50, 3), 50);
    let mut s = f.clone();
    s.sort();
    s.dedup();
    assert_eq!(s.len(), 50);
}

/// A seeded permutation of `0..n`.
pub(crate) fn permutation(n: usize, seed: u64) -> Vec<usize> {
    let mut p: Vec<usize> = (0..n).collect();
    Rng::new(seed).shuffle(&mut p);
    p
}

#[test]
fn ball_query_matches_the_reference() {
    for pos in [cloud(500, 5), lattice()] {
        let centres = pick(&pos, &farthest_points(&pos, 60));
        for (r, k) in [(0.05, 4), (0.15, 8), (0.25, 32), (2.0, 16)] {
            let got = ball_query(&pos, &centres, r, k);
            assert_eq!(got.len(), centres.len() * k);
            for (c, row) in centres.iter().zip(got.chunks(k)) {
                assert_eq!(row, ball_reference(&pos, c, r, k), "r {r} k {k}");
            }
        }
    }
    // A centre away from every point gets its nearest.
    let pos = cloud(40, 6);
    let far = [[5.0f32, 5.0, 5.0]];
    assert_eq!(ball_query(&pos, &far, 0.1, 3), vec![knn_reference(&pos, &far[0], 1)[0]; 3]);
}

#[test]
fn knn_matches_the_reference() {
    for pos in [cloud(600, 7), lattice()] {
        let mut queries = cloud(50, 8);
        queries.extend(pick(&pos, &[0, 3, 9]));
        queries.push([-2.0, 0.5, 3.0]); // outside the cloud
        for k in [1, 3, 16, 24] {
            let got = knn(&pos, &queries, k);
            for (q, row) in queries.iter().zip(got.chunks(k)) {
                assert_eq!(row, knn_reference(&pos, q, k), "k {k} at {q:?}");
            }
        }
    }
    // A cloud of one huge spread still answers (the grid is capped, the answer exact).
    let mut pos = cloud(100, 9);
    pos.push([1e6, 0.0, 0.0]);
    let q = [[0.5f32, 0.5, 0.5], [9e5, 0.0, 0.0]];
    let got = knn(&pos, &q, 5);
    for (q, row) in q.iter().zip(got.chunks(5)) {
        assert_eq!(row, knn_reference(&pos, q, 5));
    }
}

#[test]
fn three_nn_weights_interpolate() {
    let known = cloud(80, 10);
    let queries = cloud(30, 11);
    let (idx, w) = three_nn(&known, &queries);
    for (q, (row, wr)) in queries.iter().zip(idx.chunks(3).zip(w.chunks(3))) {
        assert_eq!(row, knn_reference(&known, q, 3));
        assert!((wr.iter().sum::<f32>() - 1.0).abs() < 1e-6);
        assert!(wr[0] >= wr[1] && wr[1] >= wr[2]);
    }
    // At a known point the weight is (almost) all its own.
    let (idx, w) = three_nn(&known, &known[..1]);
    assert_eq!(idx[0], 0);
    assert!(w[0] > 0.999);
    // Fewer than three known points: the missing ones weigh nothing.
    let (idx, w) = three_nn(&known[..2], &queries[..1]);
    assert_eq!(idx.len(), 3);
    assert_eq!(w[2], 0.0);
    assert!((w[0] + w[1] - 1.0).abs() < 1e-6);
}
