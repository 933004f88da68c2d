//! Voting: the faces assigned to a CAD surface elect its class, erring towards the more
//! refined mesh; and grading a surface's class against the truth by refinement.
//!
//! Each face votes for every class in its set (its conformal prediction set, or its top-1
//! class as a one-hot set). Two rules ([`VoteRule`]) decide from the votes:
//!
//! - [`VoteRule::Paper`], the paper's wording and the default: a class voted by more than
//!   half of the surface's faces wins when it is the only one ([`Decision::Majority`]);
//!   otherwise (no majority, or several, as prediction sets allow) the more refined of the
//!   two most-voted classes wins (equal votes: lower class index first; equal ranks: the
//!   more voted), [`Decision::Conservative`].
//! - [`VoteRule::Strict`]: as the paper's, but where several classes hold a majority the
//!   most refined of the two leading classes *and of every majority class* wins, so a
//!   class in more than half the sets is never passed over for a coarser one. It removes
//!   under-refinements the paper's rule leaves when sets are large, at the price of more
//!   over-refinement.
//!
//! With one-hot sets (top-1 voting) both rules decide alike: one class at most can hold a
//! majority, and it then leads alone.
//!
//! Decisions beyond the paper's wording, for both rules:
//! - An empty set votes for nothing but its face still counts in the surface's total, and
//!   makes a majority harder. Calibrated sets are never empty unless the calibration asks
//!   for the bare rule's (`empty_sets`): an empty set there came from a face the model was
//!   surest of, not from one it doubted (see `conformal`'s doc).
//! - Only classes with at least one vote are candidates: a class no face proposed never wins.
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

/// Which rule turns a surface's votes into its class (see the module's doc).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum VoteRule {
    /// A single majority class, else the more refined of the top two.
    #[default]
    Paper,
    /// A single majority class, else the most refined of the top two and of every
    /// majority class.
    Strict,
}

impl VoteRule {
    pub const ALL: [VoteRule; 2] = [VoteRule::Paper, VoteRule::Strict];

    pub fn as_str(self) -> &'static str {
        match self {
            VoteRule::Paper => "paper",
            VoteRule::Strict => "strict",
        }
    }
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
    rule: VoteRule,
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
            let (label, decision) = decide(&votes, faces, refinement_rank, rule);
            SurfaceVote { label, votes, faces, decision }
        })
        .collect())
}

/// The class `rule` elects from a surface's `votes` per class (over `faces` faces, empty
/// sets included), with `rank` the refinement rank per class. Public so that a vote over
/// several surfaces at once (a whole part: their votes and faces summed) decides alike.
pub fn decide(votes: &[u32], faces: u32, rank: &[u32], rule: VoteRule) -> (Option<usize>, Decision) {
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
    let has_majority = |c: usize| 2 * u64::from(votes[c]) > u64::from(faces);
    let majorities = order.iter().filter(|&&c| has_majority(c)).count();
    if majorities == 1 {
        // The one majority leads: it holds more votes than every other class.
        return (Some(first), Decision::Majority);
    }
    let Some(second) = order.get(1).copied().filter(|&c| votes[c] > 0) else {
        return (Some(first), Decision::Conservative);
    };
    // The more refined of the top two; equal ranks keep the more voted (`first`).
    let mut pick = if rank[second] > rank[first] { second } else { first };
    if rule == VoteRule::Strict {
        // A class in more than half the faces' sets is as plausible as the leader: the
        // most refined of them joins, so a coarse class that merely collected more votes
        // cannot under-refine the surface.
        for &c in &order {
            if has_majority(c) && rank[c] > rank[pick] {
                pick = c;
            }
        }
    }
    (Some(pick), Decision::Conservative)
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
