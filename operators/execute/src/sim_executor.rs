//! The logic of `execute/sim`, without Zenoh: a grasp set in, one execution result out. The
//! best grasps that pass the safety checks are simulated, in rank order, on the scene's ground
//! truth (meshes posed by the frame's annotations, the table) until one succeeds or `attempts`
//! are spent; the result is that grasp's outcome.

use crate::safety::SafetyConfig;
use gasflow_datasets::synth::objects::ObjectKind;
use gasflow_hand::PandaHand;
use gasflow_hand::grasp::Grasp;
use gasflow_schemas::{ExecutionResult, GraspSet};
use gasflow_sim::trial::TargetPart;

use crate::scene_geometry::{FrameGeometry, SceneGeometry};
use crate::selection::{describe_skips, select};

/// What counts as a success, and how many tries a set gets.
#[derive(Clone, Debug, PartialEq)]
pub struct SimSettings {
    /// The kind of object to grasp and the index of its target part.
    pub kind: ObjectKind,
    pub part: u32,
    /// Friction coefficient at which force closure must hold.
    pub friction: f32,
    /// Grasps simulated per set at most, in rank order (safety-refused grasps are skipped and
    /// do not count).
    pub attempts: usize,
    pub safety: SafetyConfig,
    pub hand: PandaHand,
}

/// One simulated grasp.
#[derive(Clone, Debug, PartialEq)]
pub struct Attempt {
    pub rank: u32,
    pub success: bool,
    /// `success`, `collision`, `no_contact`, `off_target` or `no_closure`.
    pub outcome: &'static str,
    pub detail: String,
}

/// `execute/sim` minus the network: the scene, the settings, the last frame's geometry.
pub struct SimExecutor {
    pub geometry: SceneGeometry,
    pub settings: SimSettings,
    last: Option<FrameGeometry>,
}

impl SimExecutor {
    pub fn new(geometry: SceneGeometry, settings: SimSettings) -> SimExecutor {
        SimExecutor {
            geometry,
            settings,
            last: None,
        }
    }

    fn result(
        set: &GraspSet,
        rank: Option<u32>,
        success: bool,
        outcome: &str,
        detail: String,
    ) -> ExecutionResult {
        ExecutionResult {
            scene: set.scene.clone(),
            frame_index: set.frame_index,
            grasp_rank: rank,
            success,
            outcome: outcome.into(),
            detail,
        }
    }

    /// Executes a set planned on a frame captured at `captured_ns`, at `now_ns` (ns since the
    /// Unix epoch). Outcomes: those of [`Attempt`], plus `no_grasp` (empty set), `refused`
    /// (every grasp failed the safety checks), `no_target` (no object of the kind in the frame)
    /// and `error` (the set is not of this scene, or its frame's files could not be read).
    pub fn execute(&mut self, set: &GraspSet, captured_ns: u64, now_ns: u64) -> ExecutionResult {
        if !set.grasps.is_empty() && set.scene != self.geometry.name {
            let detail = format!(
                "the grasp set is of scene `{}`, this executor simulates scene `{}`",
                set.scene, self.geometry.name
            );
            return Self::result(set, None, false, "error", detail);
        }
        let selection = match select(set, captured_ns, now_ns, &self.settings.safety) {
            Ok(s) => s,
            Err(e) => return e.to_result(set),
        };
        if self
            .last
            .as_ref()
            .is_none_or(|g| g.frame != set.frame_index)
        {
            self.last = None;
            match self.geometry.frame(set.frame_index) {
                Ok(g) => self.last = Some(g),
                Err(e) => {
                    let detail = format!(
                        "scene `{}` frame {}: {e}",
                        self.geometry.name, set.frame_index
                    );
                    return Self::result(set, None, false, "error", detail);
                }
            }
        }
        let frame = self.last.as_ref().expect("set just above");
        let s = &self.settings;
        let targets = frame.objects_of_kind(s.kind);
        if targets.is_empty() {
            let detail = format!(
                "frame {} of scene `{}` holds no {}",
                set.frame_index,
                self.geometry.name,
                s.kind.name()
            );
            return Self::result(set, None, false, "no_target", detail);
        }
        let mut attempts: Vec<Attempt> = Vec::new();
        for &rank in selection.executable.iter().take(s.attempts.max(1)) {
            let grasp = Grasp::from_graspnet_array(&set.grasps[rank as usize])
                .expect("select checked the array");
            let attempt = simulate_grasp(frame, &targets, &grasp, rank, s);
            let done = attempt.success;
            attempts.push(attempt);
            if done {
                break;
            }
        }
        let last = attempts
            .last()
            .expect("select returns at least one executable grasp")
            .clone();
        let mut detail = Vec::new();
        if !selection.skipped.is_empty() {
            detail.push(describe_skips(&selection.skipped));
        }
        for a in &attempts[..attempts.len() - 1] {
            detail.push(format!("rank {}: {} ({})", a.rank, a.outcome, a.detail));
        }
        detail.push(format!("rank {}: {}", last.rank, last.detail));
        Self::result(
            set,
            Some(last.rank),
            last.success,
            last.outcome,
            detail.join("; "),
        )
    }
}

/// Simulates one grasp (camera frame) against the frame's ground truth; `targets` are the
/// objects of the target kind (the part must be theirs).
pub fn simulate_grasp(
    frame: &FrameGeometry,
    targets: &[usize],
    grasp: &Grasp,
    rank: u32,
    s: &SimSettings,
) -> Attempt {
    let part = Some(s.part);
    let mut outcome = frame.scene.simulate(
        grasp,
        &TargetPart {
            object: targets[0],
            part,
        },
        &s.hand,
    );
    // With several objects of the kind, the target is the one the jaws touch.
    if outcome.collision.is_none()
        && !outcome.on_target
        && let Some(c) = &outcome.contacts
        && c[0].object != targets[0]
        && targets.contains(&c[0].object)
    {
        outcome = frame.scene.simulate(
            grasp,
            &TargetPart {
                object: c[0].object,
                part,
            },
            &s.hand,
        );
    }
    let target_name = format!(
        "{}'s {}",
        s.kind.name(),
        s.kind.parts().get(s.part as usize).unwrap_or(&"?")
    );
    let attempt = |success, outcome, detail| Attempt {
        rank,
        success,
        outcome,
        detail,
    };
    if let Some(c) = outcome.collision {
        return attempt(false, "collision", format!("the hand collides: {c}"));
    }
    let Some(contacts) = outcome.contacts else {
        return attempt(
            false,
            "no_contact",
            "a jaw closes without touching anything".into(),
        );
    };
    let (a, b) = (
        frame.describe(contacts[0].object, contacts[0].part),
        frame.describe(contacts[1].object, contacts[1].part),
    );
    let touched = if a == b {
        format!("both jaws on {a}")
    } else {
        format!("jaws on {a} and {b}")
    };
    if !outcome.on_target {
        return attempt(
            false,
            "off_target",
            format!("the contact patches are not all on the {target_name} ({touched})"),
        );
    }
    let mu = outcome.required_friction;
    if outcome.success_at(s.friction) {
        attempt(
            true,
            "success",
            format!(
                "force closure on the {target_name} at mu {mu:.2} <= {} ({touched})",
                s.friction
            ),
        )
    } else if mu.is_finite() {
        attempt(
            false,
            "no_closure",
            format!(
                "the contacts on the {target_name} need mu {mu:.2} for force closure, more than {}",
                s.friction
            ),
        )
    } else {
        attempt(
            false,
            "no_closure",
            format!("the contacts on the {target_name} are in force closure at no friction"),
        )
    }
}
