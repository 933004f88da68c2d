//! Voting: the faces assigned to a CAD surface elect its class, erring towards the more
//! refined mesh; and grading a surface's class against the truth by refinement.
//!
//! Each face votes for every class in its set (its conformal prediction set, or its top-1
//! class as a one-hot set). A class voted by more than half of the surface's faces wins
//! ([`Decision::Majority`]). Otherwise, of the two most-voted classes (equal votes: lower
//! class index first), the one with the higher refinement rank wins, equal ranks keeping the
//! most voted ([`Decision::Conservative`]).
//!
//! Decisions beyond the paper's wording:
//! - An empty set votes for nothing but its face still counts in the surface's total: the
//!   model is unsure of every class, so it pushes none, and it makes a majority harder.
//! - Only classes with at least one vote are candidates: a class no face proposed never wins.
//! - Sets can give several classes a majority; a majority decides only when it is unique,
//!   otherwise the more refined of the two most voted wins ([`Decision::Conservative`]), so
//!   a coarse class that merely collected more votes cannot under-refine the surface.
//! - A surface whose faces all have empty sets gets the most refined class (equal ranks:
//!   lower index), [`Decision::NoVotes`]: it cannot be under-refined.
//! - A surface with no faces gets no class ([`Decision::NoFaces`]).

use super::CadError;
use serde::{Deserialize, Serialize};

/// How a surface's class was decided.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Decision {
    Majority,
    Conservative,
    NoVotes,
    NoFaces,
}

/// The outcome of one surface's vote.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct SurfaceVote {
    /// The elected class; `None` when no face was assigned.
    pub label: Option<usize>,
    /// Votes per class.
    pub votes: Vec<u32>,
    /// Faces assigned to the surface (empty sets included).
    pub faces: u32,
    pub decision: Decision,
}

/// Votes per surface. `assignments[i]` is face i's surface; `face_sets[i][c]` whether face i
/// votes for class c; `refinement_rank[c]` how refined a mesh class c needs (higher = finer),
/// from the rules database.
pub fn vote(
    assignments: &[usize],
    face_sets: &[Vec<bool>],
    n_surfaces: usize,
    refinement_rank: &[u32],
) -> Result<Vec<SurfaceVote>, CadError> {
    let classes = refinement_rank.len();
    if classes == 0 {
        return Err(CadError::NoClasses);
    }
    if assignments.len() != face_sets.len() {
        return Err(CadError::LengthMismatch { assignments: assignments.len(), sets: face_sets.len() });
    }
    if assignments.len() > u32::MAX as usize {
        return Err(CadError::TooManyFaces { faces: assignments.len() });
    }
    let mut votes = vec![vec![0u32; classes]; n_surfaces];
    let mut faces = vec![0u32; n_surfaces];
    for (face, (&s, set)) in assignments.iter().zip(face_sets).enumerate() {
        if s >= n_surfaces {
            return Err(CadError::AssignmentOutOfRange { face, surface: s, n_surfaces });
        }
        if set.len() != classes {
            return Err(CadError::SetWidth { face, expected: classes, found: set.len() });
        }
        faces[s] += 1;
        for (c, _) in set.iter().enumerate().filter(|(_, &b)| b) {
            votes[s][c] += 1;
        }
    }
    Ok(votes
        .into_iter()
        .zip(faces)
        .map(|(votes, faces)| {
            let (label, decision) = decide(&votes, faces, refinement_rank);
            SurfaceVote { label, votes, faces, decision }
        })
        .collect())
}

fn decide(votes: &[u32], faces: u32, rank: &[u32]) -> (Option<usize>, Decision) {
    if faces == 0 {
        return (None, Decision::NoFaces);
    }
    let mut order: Vec<usize> = (0..votes.len()).collect();
    order.sort_by(|&a, &b| votes[b].cmp(&votes[a]).then(a.cmp(&b)));
    let first = order[0];
    if votes[first] == 0 {
        // max_by keeps the last maximum; reversed iteration makes that the lowest index.
        let finest = (0..rank.len()).rev().max_by_key(|&c| rank[c]).unwrap_or(0);
        return (Some(finest), Decision::NoVotes);
    }
    let second = order.get(1).copied().filter(|&c| votes[c] > 0);
    let has_majority = |c: usize| 2 * u64::from(votes[c]) > u64::from(faces);
    let majority = has_majority(first);
    // With prediction sets a face votes for several classes, so several classes can hold
    // a majority; a majority decides only when it is unique, else the conservative rule
    // applies: the most refined of the two leading classes and of every class holding a
    // majority (a class in more than half the faces' sets is as plausible as the leader),
    // so a surface is never under-refined by a coarse class that merely collected more
    // votes. Equal ranks go to the class with more votes.
    let contested = second.is_some_and(|s| votes[s] == votes[first] || has_majority(s));
    match second {
        Some(s) if contested || !majority => {
            let mut pick = first;
            for &c in &order {
                if (c == s || has_majority(c)) && rank[c] > rank[pick] {
                    pick = c;
                }
            }
            (Some(pick), Decision::Conservative)
        }
        _ if majority => (Some(first), Decision::Majority),
        _ => (Some(first), Decision::Conservative),
    }
}

/// A surface's class against its true class.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Refinement {
    Correct,
    /// The assigned class needs a coarser mesh (lower rank) than the true one: the dangerous
    /// error, the one conformal voting is there to prevent.
    UnderRefined,
    /// The assigned class needs a finer mesh: costs cells, not accuracy.
    OverRefined,
    /// Wrong class with the same rank: the mesh settings may still differ (rank orders
    /// refinement only), so it is an error, but neither under- nor over-refined.
    WrongSameLevel,
}

/// Grades `assigned` against `truth` by their refinement ranks.
pub fn refinement(assigned: usize, truth: usize, refinement_rank: &[u32]) -> Result<Refinement, CadError> {
    let classes = refinement_rank.len();
    for class in [assigned, truth] {
        if class >= classes {
            return Err(CadError::ClassOutOfRange { class, classes });
        }
    }
    let (a, t) = (refinement_rank[assigned], refinement_rank[truth]);
    Ok(if assigned == truth {
        Refinement::Correct
    } else if a < t {
        Refinement::UnderRefined
    } else if a > t {
        Refinement::OverRefined
    } else {
        Refinement::WrongSameLevel
    })
}

/// Surface classification tallied as in the paper's results table (also the counts of
/// the evaluate stage's `evaluation.json`, read back strictly).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RefinementCounts {
    pub surfaces: u32,
    pub correct: u32,
    pub under_refined: u32,
    pub over_refined: u32,
    pub wrong_same_level: u32,
    /// Surfaces without a label (no faces): a mapping gap, not a classification error, so
    /// counted apart and left out of the accuracy.
    pub unlabelled: u32,
}

impl RefinementCounts {
    /// Under-refined + over-refined + wrong at the same level.
    pub fn incorrect(&self) -> u32 {
        self.under_refined + self.over_refined + self.wrong_same_level
    }

    /// Correct / labelled surfaces; `None` when none is labelled.
    pub fn accuracy(&self) -> Option<f64> {
        let labelled = self.surfaces.saturating_sub(self.unlabelled);
        (labelled > 0).then(|| f64::from(self.correct) / f64::from(labelled))
    }
}

/// Grades every surface's label (e.g. from [`vote`]) against the true classes.
pub fn tally(labels: &[Option<usize>], truth: &[usize], refinement_rank: &[u32]) -> Result<RefinementCounts, CadError> {
    if labels.len() != truth.len() {
        return Err(CadError::TruthLength { expected: labels.len(), found: truth.len() });
    }
    let surfaces = u32::try_from(labels.len()).map_err(|_| CadError::TooManyFaces { faces: labels.len() })?;
    let mut n = RefinementCounts { surfaces, ..Default::default() };
    for (l, &t) in labels.iter().zip(truth) {
        match l {
            None => n.unlabelled += 1,
            Some(a) => match refinement(*a, t, refinement_rank)? {
                Refinement::Correct => n.correct += 1,
                Refinement::UnderRefined => n.under_refined += 1,
                Refinement::OverRefined => n.over_refined += 1,
                Refinement::WrongSameLevel => n.wrong_same_level += 1,
            },
        }
    }
    Ok(n)
}
