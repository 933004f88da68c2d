//! CAD mapping: kd-tree assignment against brute force, the voting rule, refinement grading,
//! and (release, `--nocapture`) the assignment benchmark.

use hangar_cad::cad::{
    assign_brute_force, assign_nearest, bench_assign, decide, refinement, tally, vote, CadError, Decision,
    NearestSurface, Refinement, SurfacePoints, SurfaceVote, VoteRule,
};

/// The reference data's classes: 0 fuselage, 1 stabilizer, 2 engine, 3 wing. Ranks as a rules
/// database might give them (wing finest, engine given the stabilizer's rank here); only
/// tests hold such numbers.
const RANK: [u32; 4] = [1, 2, 2, 3];
const FUS: usize = 0;
const STAB: usize = 1;
const ENG: usize = 2;
const WING: usize = 3;

struct Rng(u64);

impl Rng {
    fn f64(&mut self) -> f64 {
        // xorshift64*: continuous coordinates, so exact distance ties do not occur.
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        (self.0.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 11) as f64 / (1u64 << 53) as f64
    }

    fn point(&mut self) -> [f64; 3] {
        [self.f64(), self.f64(), self.f64()]
    }
}

#[test]
fn kd_tree_equals_brute_force_on_random_data() {
    let mut r = Rng(0x1234_5678_9abc_def1);
    for (n_surfaces, n_points, n_faces) in [(1, 50, 200), (7, 3000, 2000), (40, 20_000, 3000)] {
        let samples: Vec<(usize, [f64; 3])> =
            (0..n_points).map(|_| ((r.f64() * n_surfaces as f64) as usize, r.point())).collect();
        let s = SurfacePoints::new(n_surfaces, samples).unwrap();
        // Centroids inside and well outside the sampled box.
        let faces: Vec<[f64; 3]> = (0..n_faces).map(|_| r.point().map(|v| v * 1.6 - 0.3)).collect();
        let kd = assign_nearest(&faces, &s).unwrap();
        assert_eq!(kd, assign_brute_force(&faces, &s).unwrap(), "{n_surfaces} surfaces, {n_points} points");
        // A reused index gives the same answer.
        assert_eq!(NearestSurface::new(&s).unwrap().assign(&faces).unwrap(), kd);
    }
}

#[test]
fn grids_per_surface_map_faces_to_their_own_surface() {
    // Two parallel square grids, z = 0 and z = 1; faces just above or below each.
    let grid = |z: f64| -> Vec<[f64; 3]> {
        (0..11).flat_map(|i| (0..11).map(move |j| [i as f64 / 10.0, j as f64 / 10.0, z])).collect()
    };
    let s = SurfacePoints::from_grids(&[grid(0.0), grid(1.0)]).unwrap();
    let mut r = Rng(99);
    let faces: Vec<[f64; 3]> = (0..500).map(|k| [r.f64(), r.f64(), (k % 2) as f64 + 0.05 * (r.f64() - 0.5)]).collect();
    let got = assign_nearest(&faces, &s).unwrap();
    assert!(got.iter().enumerate().all(|(k, &j)| j == k % 2));
}

fn one_hot(c: usize) -> Vec<bool> {
    (0..4).map(|k| k == c).collect()
}

fn set(cs: &[usize]) -> Vec<bool> {
    (0..4).map(|k| cs.contains(&k)).collect()
}

/// Votes of one surface (surface 0) from its faces' sets, by the paper's rule; asserts that
/// the strict rule decides alike unless several classes hold a majority.
fn one_surface(sets: Vec<Vec<bool>>) -> SurfaceVote {
    let paper = one_surface_by(VoteRule::Paper, &sets);
    let majorities = paper.votes.iter().filter(|&&v| 2 * v > paper.faces).count();
    if majorities < 2 {
        assert_eq!(one_surface_by(VoteRule::Strict, &sets), paper, "the rules differ only on several majorities");
    }
    paper
}

fn one_surface_by(rule: VoteRule, sets: &[Vec<bool>]) -> SurfaceVote {
    let assign = vec![0; sets.len()];
    vote(&assign, sets, 1, &RANK, rule).unwrap().remove(0)
}

#[test]
fn majority_wins() {
    let v = one_surface(vec![one_hot(FUS), one_hot(FUS), one_hot(WING)]);
    assert_eq!((v.label, v.decision), (Some(FUS), Decision::Majority));
    assert_eq!((v.votes.clone(), v.faces), (vec![2, 0, 0, 1], 3));
    // Sets: fuselage in every set, wing in one: fuselage has the majority, no conservatism.
    let v = one_surface(vec![set(&[FUS]), set(&[FUS, WING]), set(&[FUS])]);
    assert_eq!((v.label, v.decision), (Some(FUS), Decision::Majority));
    // Two classes above half: no unique majority, so the conservative rule picks the more
    // refined of the two leading classes (the stabilizer), never the coarse one.
    let v = one_surface(vec![set(&[FUS, STAB]), set(&[FUS, STAB]), set(&[FUS])]);
    assert_eq!((v.label, v.decision), (Some(STAB), Decision::Conservative));
}

#[test]
fn exactly_half_is_no_majority() {
    // 2 of 4 is not more than half: the more refined of the top two (fuselage, and the
    // stabilizer, which beats the wing to second place on the lower class index).
    let v = one_surface(vec![one_hot(FUS), one_hot(FUS), one_hot(WING), one_hot(STAB)]);
    assert_eq!((v.label, v.decision), (Some(STAB), Decision::Conservative));
}

#[test]
fn tie_between_two_classes_goes_to_the_more_refined() {
    let v = one_surface(vec![one_hot(WING), one_hot(FUS), one_hot(FUS), one_hot(WING)]);
    assert_eq!((v.label, v.decision), (Some(WING), Decision::Conservative));
    // Tied majorities (every set holds both) also go to the more refined.
    let v = one_surface(vec![set(&[FUS, STAB]); 3]);
    assert_eq!((v.label, v.decision), (Some(STAB), Decision::Conservative));
    // Equal votes and equal ranks: the lower class index.
    let v = one_surface(vec![one_hot(ENG), one_hot(STAB)]);
    assert_eq!(v.label, Some(STAB));
}

#[test]
fn no_majority_picks_the_more_refined_of_the_top_two() {
    // fuselage 3, stabilizer 2, wing 1 of 6 faces: top two are fuselage and stabilizer.
    let sets = vec![one_hot(FUS), one_hot(FUS), one_hot(FUS), one_hot(STAB), one_hot(STAB), one_hot(WING)];
    let v = one_surface(sets);
    assert_eq!((v.label, v.decision), (Some(STAB), Decision::Conservative));
    // Ties in vote count for the second place: the lower class index is the runner-up.
    let v = one_surface(vec![one_hot(FUS), one_hot(FUS), one_hot(STAB), one_hot(WING), one_hot(ENG)]);
    assert_eq!(v.label, Some(STAB));
    // The top class is the more refined one: it stays.
    let v = one_surface(vec![one_hot(WING), one_hot(WING), one_hot(FUS), one_hot(STAB), one_hot(ENG)]);
    assert_eq!((v.label, v.decision), (Some(WING), Decision::Conservative));
}

#[test]
fn several_majorities_go_to_the_top_two_or_strictly_to_the_most_refined_of_them() {
    // Four faces: fuselage in every set, engine in three, wing in three, stabilizer in one.
    // Fuselage and engine lead (engine before wing on the lower class index).
    let sets = vec![set(&[FUS, ENG, WING]), set(&[FUS, ENG, WING]), set(&[FUS, ENG, WING]), set(&[FUS, STAB])];
    let paper = one_surface_by(VoteRule::Paper, &sets);
    assert_eq!(paper.votes, vec![4, 1, 3, 3]);
    // The paper's rule: no single majority, so the more refined of the top two.
    assert_eq!((paper.label, paper.decision), (Some(ENG), Decision::Conservative));
    // The strict rule: wing holds a majority too and needs the finest mesh.
    let strict = one_surface_by(VoteRule::Strict, &sets);
    assert_eq!((strict.label, strict.decision), (Some(WING), Decision::Conservative));
    // A class without a majority does not join: both rules take the top two's finer.
    let sets = vec![set(&[FUS, ENG]), set(&[FUS, ENG]), set(&[FUS, ENG]), set(&[FUS, WING])];
    for rule in VoteRule::ALL {
        let v = one_surface_by(rule, &sets);
        assert_eq!((v.label, v.decision), (Some(ENG), Decision::Conservative), "{rule:?}");
    }
}

#[test]
fn the_decision_over_summed_votes_is_the_vote_of_the_faces_together() {
    // Two surfaces of one part: deciding their summed votes equals voting all their faces
    // as one surface (what a part-level Table 2 relies on).
    let sets = vec![set(&[FUS, WING]), set(&[WING]), set(&[FUS]), set(&[FUS, STAB]), set(&[STAB])];
    for rule in VoteRule::ALL {
        let split = vote(&[0, 0, 1, 1, 1], &sets, 2, &RANK, rule).unwrap();
        let summed: Vec<u32> = (0..4).map(|c| split[0].votes[c] + split[1].votes[c]).collect();
        let together = one_surface_by(rule, &sets);
        assert_eq!(decide(&summed, split[0].faces + split[1].faces, &RANK, rule), (together.label, together.decision));
    }
}

#[test]
fn empty_sets_count_as_faces_but_vote_for_nothing() {
    // 2 fuselage votes of 5 faces (3 empty sets): no majority, and the only voted class wins.
    let e = set(&[]);
    let v = one_surface(vec![one_hot(FUS), one_hot(FUS), e.clone(), e.clone(), e.clone()]);
    assert_eq!(v.faces, 5);
    assert_eq!(v.votes, vec![2, 0, 0, 0]);
    assert_eq!((v.label, v.decision), (Some(FUS), Decision::Conservative));
    // Without the empty sets the same votes are a majority.
    let v = one_surface(vec![one_hot(FUS), one_hot(FUS), one_hot(WING)]);
    assert_eq!(v.decision, Decision::Majority);
    // Only empty sets: the most refined class, flagged.
    let v = one_surface(vec![e.clone(), e]);
    assert_eq!((v.label, v.decision), (Some(WING), Decision::NoVotes));
}

#[test]
fn surfaces_without_faces_get_no_label() {
    let out = vote(&[0, 2, 2], &[one_hot(FUS), one_hot(WING), one_hot(WING)], 4, &RANK, VoteRule::Paper).unwrap();
    assert_eq!(out.len(), 4);
    assert_eq!(out[0].label, Some(FUS));
    assert_eq!((out[1].label, out[1].decision, out[1].faces), (None, Decision::NoFaces, 0));
    assert_eq!(out[2].label, Some(WING));
    assert_eq!(out[3].decision, Decision::NoFaces);
}

#[test]
fn bad_vote_input_is_an_error() {
    assert!(matches!(vote(&[0], &[], 1, &RANK, VoteRule::Paper), Err(CadError::LengthMismatch { .. })));
    assert!(matches!(
        vote(&[3], &[one_hot(0)], 2, &RANK, VoteRule::Paper),
        Err(CadError::AssignmentOutOfRange { face: 0, .. })
    ));
    let e = vote(&[0, 0], &[one_hot(0), vec![true]], 1, &RANK, VoteRule::Paper).unwrap_err();
    assert!(e.to_string().starts_with("face 1:"), "{e}");
    assert!(matches!(vote(&[0], &[vec![]], 1, &[], VoteRule::Paper), Err(CadError::NoClasses)));
}

#[test]
fn refinement_grading() {
    assert_eq!(refinement(WING, WING, &RANK).unwrap(), Refinement::Correct);
    assert_eq!(refinement(FUS, WING, &RANK).unwrap(), Refinement::UnderRefined);
    assert_eq!(refinement(STAB, WING, &RANK).unwrap(), Refinement::UnderRefined);
    assert_eq!(refinement(WING, FUS, &RANK).unwrap(), Refinement::OverRefined);
    assert_eq!(refinement(STAB, ENG, &RANK).unwrap(), Refinement::WrongSameLevel);
    assert!(matches!(refinement(4, 0, &RANK), Err(CadError::ClassOutOfRange { class: 4, .. })));

    let labels = [Some(WING), Some(FUS), Some(WING), Some(ENG), None, Some(FUS)];
    let truth = [WING, WING, FUS, STAB, FUS, FUS];
    let n = tally(&labels, &truth, &RANK).unwrap();
    assert_eq!(
        (n.surfaces, n.correct, n.under_refined, n.over_refined, n.wrong_same_level, n.unlabelled),
        (6, 2, 1, 1, 1, 1)
    );
    assert_eq!(n.incorrect(), 3);
    assert_eq!(n.accuracy(), Some(0.4));
    assert!(tally(&labels, &truth[..2], &RANK).is_err());
}

#[test]
fn conformal_sets_avoid_under_refinement_where_top1_fails() {
    // A wing surface whose faces the model half-confuses with the fuselage: top-1 votes
    // elect the fuselage (under-refined); sets holding both elect the wing.
    let top1 = [vec![one_hot(FUS); 6], vec![one_hot(WING); 4]].concat();
    let sets = [vec![set(&[FUS, WING]); 6], vec![one_hot(WING); 4]].concat();
    let a = one_surface(top1).label.unwrap();
    let b = one_surface(sets).label.unwrap();
    assert_eq!(refinement(a, WING, &RANK).unwrap(), Refinement::UnderRefined);
    assert_eq!(refinement(b, WING, &RANK).unwrap(), Refinement::Correct);
}

/// The target case: 100k faces, 1M sampled points. Meaningful in release:
/// `cargo test --release --test cad -- --nocapture bench`.
#[test]
fn bench_cadmap() {
    let (faces, points) = if cfg!(debug_assertions) { (10_000, 100_000) } else { (100_000, 1_000_000) };
    let r = bench_assign(faces, points, 7).unwrap();
    println!(
        "cadmap bench: {} faces, {} points, {} surfaces: kd-tree {:.3} s (build {:.3} s, queries {:.3} s); \
         brute force ~{:.1} s (timed on {} faces); speedup ~{:.0}x; agree {}",
        r.faces,
        r.points,
        r.surfaces,
        r.kd_s,
        r.build_s,
        r.query_s,
        r.brute_s_estimated,
        r.brute_faces,
        r.speedup,
        r.agree
    );
    assert!(r.agree);
    assert!(r.speedup > 1.0);
}
