//! The registry of the five CDE tasks: what each is called, what it asks, which object it is about.

use crate::error::{Error, Result};

/// Static facts about one task. Geometry and physics live in `cde-envs`; this is what the agent,
/// the concept pipeline and the command line need to know.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TaskSpec {
    /// Registry id, as typed on the command line (`microwave`).
    pub id: &'static str,
    /// The natural-language task description the LLM is prompted with (paper, section 3).
    pub description: &'static str,
    /// Concept object names, one mask each: what the paper's LLM step returns for this task.
    pub concepts: &'static [&'static str],
    /// Agent steps per episode before truncation (kitchen 280: Gymnasium-Robotics registration;
    /// Lift 250: an assumption, the paper gives no horizon; robosuite's default is 1000, PSL's 500).
    pub episode_steps: u32,
    /// Env steps per agent step (1 for the kitchen and robosuite, as in PSL's configs,
    /// mihdalal/planseqlearn `cfgs/task/kitchen.yaml`, `cfgs/task/robosuite.yaml`).
    pub action_repeat: u32,
    /// Action components: `(dx, dy, dz, gripper)`.
    pub action_dim: usize,
}

const KITCHEN_EPISODE_STEPS: u32 = 280;
const LIFT_EPISODE_STEPS: u32 = 250;

static TASKS: [TaskSpec; 5] = [
    TaskSpec {
        id: "microwave",
        description: "Open the microwave door",
        concepts: &["microwave door handle"],
        episode_steps: KITCHEN_EPISODE_STEPS,
        action_repeat: 1,
        action_dim: 4,
    },
    TaskSpec {
        id: "knob",
        description: "Turn the top burner knob",
        concepts: &["stove knob"],
        episode_steps: KITCHEN_EPISODE_STEPS,
        action_repeat: 1,
        action_dim: 4,
    },
    TaskSpec {
        id: "switch",
        description: "Turn on the light switch",
        concepts: &["light switch"],
        episode_steps: KITCHEN_EPISODE_STEPS,
        action_repeat: 1,
        action_dim: 4,
    },
    TaskSpec {
        id: "cabinet",
        description: "Open the slide cabinet",
        concepts: &["slide cabinet handle"],
        episode_steps: KITCHEN_EPISODE_STEPS,
        action_repeat: 1,
        action_dim: 4,
    },
    TaskSpec {
        id: "lift",
        description: "Lift the cube",
        concepts: &["cube"],
        episode_steps: LIFT_EPISODE_STEPS,
        action_repeat: 1,
        action_dim: 4,
    },
];

impl TaskSpec {
    /// Looks a task up by id; an unknown id is an error that lists the valid ones.
    pub fn get(id: &str) -> Result<&'static TaskSpec> {
        TASKS.iter().find(|task| task.id == id).ok_or_else(|| Error::UnknownTask {
            id: id.to_owned(),
            valid: TaskSpec::ids().join(", "),
        })
    }

    /// All registered tasks, kitchen first.
    pub fn all() -> &'static [TaskSpec] {
        &TASKS
    }

    /// The registered ids.
    pub fn ids() -> Vec<&'static str> {
        TASKS.iter().map(|task| task.id).collect()
    }

    /// The concept names as owned strings (what envs and mask sources hold).
    pub fn concept_names(&self) -> Vec<String> {
        self.concepts.iter().map(|c| (*c).to_owned()).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_five_paper_tasks_are_registered() {
        assert_eq!(TaskSpec::ids(), ["microwave", "knob", "switch", "cabinet", "lift"]);
        let microwave = TaskSpec::get("microwave").unwrap();
        assert_eq!(microwave.description, "Open the microwave door");
        assert_eq!(microwave.concepts, ["microwave door handle"]); // the paper's GPT-4 output
        assert_eq!(microwave.episode_steps, 280);
    }

    #[test]
    fn unknown_task_lists_the_valid_ones() {
        let err = TaskSpec::get("kettle").unwrap_err().to_string();
        assert_eq!(err, "unknown task `kettle`; valid tasks are: microwave, knob, switch, cabinet, lift");
    }
}
