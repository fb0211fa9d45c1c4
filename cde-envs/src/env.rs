//! `TaskEnv`: one task on Rapier behind `cde_core::Env`.

use std::sync::Arc;

use cde_core::{Action, Env, Image, Mask, Observation, Step, StepInfo, TaskSpec};
use cde_render::{Frame, Renderer, Scene};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::config::{EnvConfig, FingerVisual, RenderQuality, ResolvedConfig, RewardMode, Shaping};
use crate::controller::EeController;
use crate::error::{Error, Result};
use crate::policy::{PrivilegedState, ScriptedPolicy};
use crate::randomize::{self, Appearance};
use crate::reward::ExplorationMeasures;
use crate::snapshot::{MeshTable, RenderContext, scene, wrist_camera};
use crate::tasks::{ObjectState, Task, TaskWorld, task};

/// Builds the env for a task id. `renderer` must be given when `cfg.render` is true (and must draw
/// frames of the camera's size); envs of one process should share one renderer.
pub fn make_env(
    task_id: &str,
    cfg: &EnvConfig,
    renderer: Option<Arc<Renderer>>,
) -> cde_core::Result<TaskEnv> {
    let task = task(task_id, cfg.knob)?;
    let resolved = cfg.resolve(&task.defaults())?;
    let template = task.build(&resolved);
    let render = render_context(&resolved, renderer, &template)?;
    Ok(TaskEnv::from_parts(task, resolved, template, render))
}

/// How `task_id` draws the fingers under `cfg`: its `finger_visual`, or the task's reference look
/// when that is `None`. A trainer writes it into a run's saved config, so that the run keeps its
/// look if the default ever changes.
pub fn finger_visual_of(task_id: &str, cfg: &EnvConfig) -> cde_core::Result<FingerVisual> {
    Ok(cfg.finger_visual.unwrap_or(task(task_id, cfg.knob)?.defaults().finger_visual))
}

/// The scripted reference policy of a task in its default config (waypoints over
/// [`PrivilegedState`]); [`TaskEnv::scripted_policy`] follows the env's config.
pub fn scripted_policy(task_id: &str) -> cde_core::Result<Box<dyn ScriptedPolicy>> {
    Ok(task(task_id, crate::config::Burner::Top)?.scripted_policy())
}

pub(crate) fn render_context(
    cfg: &ResolvedConfig,
    renderer: Option<Arc<Renderer>>,
    template: &TaskWorld,
) -> Result<Option<RenderContext>> {
    match (cfg.render, renderer) {
        (true, Some(renderer)) => {
            if renderer.width() != cfg.camera.width || renderer.height() != cfg.camera.height {
                return Err(Error::RendererSize {
                    renderer_width: renderer.width(),
                    renderer_height: renderer.height(),
                    camera_width: cfg.camera.width,
                    camera_height: cfg.camera.height,
                });
            }
            let meshes = Arc::new(MeshTable::upload(&renderer, &template.world.geometries)?);
            Ok(Some(RenderContext { renderer, meshes }))
        }
        (true, None) => Err(Error::RendererMissing {
            render: true,
            given: "no",
        }),
        (false, Some(_)) => Err(Error::RendererMissing {
            render: false,
            given: "a",
        }),
        (false, None) => Ok(None),
    }
}

/// The state of the running episode.
struct Episode {
    tw: TaskWorld,
    controller: EeController,
    step: u32,
    succeeded: bool,
    success: bool,
    blown_up: bool,
    measures: ExplorationMeasures,
    /// This episode's visual randomisation; `None` when `randomize.enabled` is off.
    appearance: Option<Appearance>,
}

/// What one step did to the physics, before any frame is drawn.
pub(crate) struct Outcome {
    pub reward: f32,
    pub terminated: bool,
    pub truncated: bool,
    pub info: StepInfo,
}

/// One CDE task: a Rapier world with the Panda, the task's objects, the end-effector controller,
/// the success test and (optionally) the wrist camera.
pub struct TaskEnv {
    task: Box<dyn Task>,
    cfg: ResolvedConfig,
    concepts: Vec<String>,
    concept_ids: Vec<Vec<u16>>,
    template: TaskWorld,
    episode: Episode,
    is_reset: bool,
    render: Option<RenderContext>,
}

impl TaskEnv {
    pub(crate) fn from_parts(
        task: Box<dyn Task>,
        cfg: ResolvedConfig,
        template: TaskWorld,
        render: Option<RenderContext>,
    ) -> Self {
        let concepts = task.spec().concept_names();
        let concept_ids = task.concept_object_ids();
        let tw = template.clone();
        let controller = EeController::new(&cfg, &tw.franka, &tw.world);
        let measures = measure(task.as_ref(), &tw, &tw.object.measure(&tw.world));
        let episode = Episode {
            tw,
            controller,
            step: 0,
            succeeded: false,
            success: false,
            blown_up: false,
            measures,
            appearance: None,
        };
        TaskEnv {
            task,
            cfg,
            concepts,
            concept_ids,
            template,
            episode,
            is_reset: false,
            render,
        }
    }

    /// The registry entry of this env's task.
    pub fn spec(&self) -> &'static TaskSpec {
        self.task.spec()
    }

    /// Steps per episode before truncation.
    pub fn episode_steps(&self) -> u32 {
        self.cfg.episode_steps
    }

    /// Control period (s) of one step.
    pub fn control_period_s(&self) -> f32 {
        self.cfg.control_period_s
    }

    /// Ground truth of the current state (read-only), for scripted policies and mask analysis.
    pub fn privileged(&self) -> PrivilegedState {
        let ep = &self.episode;
        let (world, franka) = (&ep.tw.world, &ep.tw.franka);
        let q = franka.joint_positions(world);
        let object = ep.tw.object.measure(world);
        PrivilegedState {
            task: self.task.spec().id,
            step: ep.step,
            tcp_m: franka.kinematics.forward(&q).tcp.as_vec3(),
            tcp_target_m: ep.controller.target(),
            max_displacement_m: self.cfg.max_displacement_m,
            finger_opening_m: franka.finger_positions(world),
            arm_q_rad: std::array::from_fn(|i| q[i] as f32),
            object_q: object.q,
            object_position_m: object.position,
            object_rotation: object.rotation,
            grasp_point_m: object.grasp_point,
            object_half_size_m: object.size_m,
            success: ep.success,
            succeeded: ep.succeeded,
        }
    }

    /// The exploration measures of the current state (after the last `reset` or `step`): the
    /// tool point's distance to the concept object's grasp point (m) and the task coordinate's
    /// progress towards the success threshold in `[0, 1]`; see [`ExplorationMeasures`]. From the
    /// same ground truth as [`TaskEnv::privileged`], never shown to the agent. A blown-up state
    /// reads an infinite distance and no progress.
    pub fn measures(&self) -> ExplorationMeasures {
        self.episode.measures
    }

    /// The scripted reference policy of this env's task and config (e.g. the configured burner).
    pub fn scripted_policy(&self) -> Box<dyn ScriptedPolicy> {
        self.task.scripted_policy()
    }

    /// Object ids that make up each concept's mask, in the order of [`Env::concepts`].
    pub fn concept_object_ids(&self) -> &[Vec<u16>] {
        &self.concept_ids
    }

    /// The renderer scene of the current state (wrist camera), in this episode's randomised look
    /// when `randomize.enabled`, or `None` without a renderer.
    pub fn scene(&self) -> Option<Scene> {
        self.scene_with(self.cfg.camera.render_quality)
    }

    /// [`TaskEnv::scene`] in the look `quality`, whatever the config's: e.g. to compare the two
    /// looks of one state. The object ids, and hence the masks, are the same in both.
    pub fn scene_with(&self, quality: RenderQuality) -> Option<Scene> {
        let ctx = self.render.as_ref()?;
        let camera = wrist_camera(
            &self.episode.tw.world,
            &self.episode.tw.franka,
            &self.cfg.camera,
        );
        let mut scene = scene(&self.episode.tw.world, &ctx.meshes, camera, quality);
        if let Some(appearance) = &self.episode.appearance {
            appearance.apply(&mut scene);
        }
        Some(scene)
    }

    pub(crate) fn render_context(&self) -> Option<&RenderContext> {
        self.render.as_ref()
    }

    /// Starts an episode without drawing a frame.
    pub(crate) fn reset_state(&mut self, seed: u64) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut tw = self.template.clone();
        self.task.randomize(&mut tw, &mut rng, &self.cfg);
        // Visual randomisation draws from a stream of its own, so the physics draw above is the
        // same with it on or off.
        let appearance = self.cfg.randomize.enabled.then(|| {
            let mut rng = randomize::appearance_rng(seed);
            randomize::place_distractors(&mut tw.world, &self.cfg.randomize, &mut rng);
            randomize::draw(
                &self.cfg.randomize,
                &tw.world.visuals,
                tw.world.lighting.lights.len(),
                &mut rng,
            )
        });
        let controller = EeController::new(&self.cfg, &tw.franka, &tw.world);
        let object = tw.object.measure(&tw.world);
        let success = self.task.is_success(&object);
        let measures = measure(self.task.as_ref(), &tw, &object);
        self.episode = Episode {
            tw,
            controller,
            step: 0,
            succeeded: success,
            success,
            blown_up: false,
            measures,
            appearance,
        };
        self.is_reset = true;
    }

    /// Advances the physics by one control period without drawing a frame.
    pub(crate) fn advance(&mut self, action: &Action) -> cde_core::Result<Outcome> {
        action.validate(self.spec().action_dim)?;
        if !self.is_reset {
            return Err(Error::NotReset.into());
        }
        let ep = &mut self.episode;
        if ep.blown_up {
            // The episode already ended; stay put until the caller resets.
            return Ok(Outcome {
                reward: 0.0,
                terminated: false,
                truncated: true,
                info: StepInfo {
                    success: false,
                    physics_blowup: true,
                },
            });
        }
        let plan = ep
            .controller
            .plan(action.as_slice(), &ep.tw.franka, &ep.tw.world);
        ep.tw
            .franka
            .set_finger_target(&mut ep.tw.world, plan.finger_m);
        let n = self.cfg.physics_substeps;
        for k in 0..n {
            ep.tw
                .franka
                .set_arm_targets(&mut ep.tw.world, &plan.at(k, n), plan.velocity());
            ep.tw.world.step();
            if ep.tw.world.is_blown_up() {
                ep.blown_up = true;
                break;
            }
        }
        ep.step += 1;
        let object: ObjectState = ep.tw.object.measure(&ep.tw.world);
        let success = !ep.blown_up && object_is_finite(&object) && self.task.is_success(&object);
        let first_success = success && !ep.succeeded;
        ep.success = success;
        ep.succeeded |= success;
        let sparse = match self.cfg.reward {
            RewardMode::PerStep => f32::from(u8::from(success)),
            RewardMode::Once => f32::from(u8::from(first_success)),
        };
        ep.measures = if ep.blown_up {
            ExplorationMeasures::BLOWN_UP
        } else {
            measure(self.task.as_ref(), &ep.tw, &object)
        };
        let reward = match self.cfg.shaping {
            Shaping::Sparse => sparse,
            // A blown-up step pays nothing, as in the sparse case.
            Shaping::Dense if ep.blown_up => 0.0,
            Shaping::Dense => self
                .task
                .dense_reward(sparse, success, &ep.measures, &ep.tw),
        };
        let terminated = success && self.cfg.terminate_on_success;
        let truncated = !terminated && (ep.blown_up || ep.step >= self.cfg.episode_steps);
        if ep.blown_up {
            tracing::warn!(
                task = self.task.spec().id,
                step = ep.step,
                "physics state went non-finite; episode truncated"
            );
        }
        Ok(Outcome {
            reward,
            terminated,
            truncated,
            info: StepInfo {
                success,
                physics_blowup: ep.blown_up,
            },
        })
    }

    /// The observation of the current state given its rendered frame (or none).
    pub(crate) fn observation(&self, frame: Option<Frame>) -> Observation {
        let ep = &self.episode;
        let (width, height) = (self.cfg.camera.width, self.cfg.camera.height);
        let tcp = ep
            .tw
            .franka
            .kinematics
            .forward(&ep.tw.franka.joint_positions(&ep.tw.world))
            .tcp
            .as_vec3();
        let ee_pos = if tcp.is_finite() {
            tcp.to_array()
        } else {
            [0.0; 3]
        };
        let (rgb, masks) = match frame {
            Some(frame) => {
                let masks = self
                    .concept_ids
                    .iter()
                    .map(|ids| frame.mask_of(ids))
                    .collect();
                (frame.rgb, masks)
            }
            None => (
                Image::new(width, height, 3),
                self.concept_ids
                    .iter()
                    .map(|_| Mask::new(width, height))
                    .collect(),
            ),
        };
        Observation {
            rgb,
            masks,
            ee_pos,
            success: ep.success,
        }
    }

    /// Renders the current state if this env renders (a blown-up state is not drawn).
    fn render_frame(&self) -> cde_core::Result<Option<Frame>> {
        if self.episode.blown_up {
            return Ok(None);
        }
        match (self.render.as_ref(), self.scene()) {
            (Some(ctx), Some(scene)) => Ok(Some(ctx.renderer.render(&scene).map_err(Error::from)?)),
            _ => Ok(None),
        }
    }

    pub(crate) fn is_blown_up(&self) -> bool {
        self.episode.blown_up
    }

    #[cfg(test)]
    pub(crate) fn world_mut_for_test(&mut self) -> &mut crate::world::World {
        &mut self.episode.tw.world
    }
}

/// The exploration measures of a task world whose object measured `object`.
fn measure(task: &dyn Task, tw: &TaskWorld, object: &ObjectState) -> ExplorationMeasures {
    let tcp = tw
        .franka
        .kinematics
        .forward(&tw.franka.joint_positions(&tw.world))
        .tcp
        .as_vec3();
    ExplorationMeasures::new(tcp, object.grasp_point, task.progress(object))
}

fn object_is_finite(object: &ObjectState) -> bool {
    object.q.is_finite() && object.position.is_finite()
}

impl Env for TaskEnv {
    fn action_dim(&self) -> usize {
        self.spec().action_dim
    }

    fn concepts(&self) -> &[String] {
        &self.concepts
    }

    fn reset(&mut self, seed: u64) -> cde_core::Result<Observation> {
        self.reset_state(seed);
        let frame = self.render_frame()?;
        Ok(self.observation(frame))
    }

    fn step(&mut self, action: &Action) -> cde_core::Result<Step> {
        let outcome = self.advance(action)?;
        let frame = self.render_frame()?;
        let obs = self.observation(frame);
        Ok(Step {
            obs,
            reward: outcome.reward,
            terminated: outcome.terminated,
            truncated: outcome.truncated,
            info: outcome.info,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::Vec3;

    #[test]
    fn the_fingers_hold_the_cube_without_sinking_into_it() {
        let mut env = make_env("lift", &EnvConfig::without_render(), None).unwrap();
        env.reset(0).unwrap();
        let mut policy = env.scripted_policy();
        let (mut deepest, mut touching_steps, mut lifted) = (0.0f32, 0, false);
        for _ in 0..80 {
            let action = policy.act(&env.privileged()).unwrap();
            let step = env.step(&action).unwrap();
            let tw = &env.episode.tw;
            let crate::tasks::TaskObject::Cube { collider, .. } = tw.object else { unreachable!("Lift's object is the cube") };
            let depths: Vec<f32> = tw.franka.finger_colliders.iter().filter_map(|f| tw.world.penetration(*f, collider)).collect();
            touching_steps += usize::from(depths.len() == 2);
            deepest = depths.into_iter().fold(deepest, f32::max);
            lifted |= step.obs.success;
            if step.done() {
                break;
            }
        }
        eprintln!("deepest finger-cube penetration {:.2} mm over {touching_steps} steps with both fingers on the cube", 1e3 * deepest);
        assert!(lifted && touching_steps > 5, "the scripted grasp holds the cube ({touching_steps} steps)");
        // Rapier's default contact softness sank the pads 10.3 mm in; robosuite's Lift in MuJoCo
        // holds its cube 0.45-0.92 mm deep (contact `dist`, measured); ours is 2.45 mm.
        assert!(deepest < 0.003, "the pads sink {:.1} mm into the cube", 1e3 * deepest);
    }

    /// The kettle's position and up axis in the world.
    fn kettle_pose(env: &TaskEnv) -> (Vec3, Vec3) {
        let world = &env.episode.tw.world;
        let body = world.body_of(crate::object_ids::KETTLE).expect("the kitchen has a kettle");
        let pose = world.body_pose(body);
        (pose.translation, pose.rotation * Vec3::Z)
    }

    /// Largest distance (m) from `start` and lowest up-axis `z` seen so far.
    fn track(env: &TaskEnv, start: Vec3, worst: &mut (f32, f32)) {
        let (at, up) = kettle_pose(env);
        worst.0 = worst.0.max((at - start).length());
        worst.1 = worst.1.min(up.z);
    }

    #[test]
    fn the_kettle_resets_to_the_xml_init_qpos_in_every_episode() {
        let mut env = make_env("microwave", &EnvConfig::without_render(), None).unwrap();
        let xml = Vec3::from(crate::kitchen::KETTLE_INIT_M);
        for seed in [0, 7, 123] {
            env.reset(seed).unwrap();
            let (at, up) = kettle_pose(&env);
            assert_eq!(at, xml, "seed {seed}: the kettle starts at the XML's init_qpos");
            assert!(up.z > 0.999_999, "seed {seed}: the kettle starts upright");
        }
    }

    #[test]
    fn the_kettle_stays_on_its_burner_while_nothing_touches_it() {
        let mut env = make_env("microwave", &EnvConfig::without_render(), None).unwrap();
        env.reset(0).unwrap();
        let (start, _) = kettle_pose(&env);
        let mut worst = (0.0f32, 1.0f32);
        for _ in 0..200 {
            let step = env.step(&Action::new(vec![0.0; 4])).unwrap();
            assert!(!step.info.physics_blowup);
            track(&env, start, &mut worst);
        }
        let (end, _) = kettle_pose(&env);
        eprintln!(
            "kettle over 200 zero-action steps: moved at most {:.3} mm (end {end}), lowest up.z {:.6}",
            1e3 * worst.0,
            worst.1
        );
        assert!(worst.0 < 0.005, "the kettle moved {:.2} mm", 1e3 * worst.0);
        assert!(worst.1 > 0.999, "the kettle tipped (up.z {})", worst.1);
        // It rests on the stove top (box bottom = body origin), not in it.
        let top = crate::kitchen::STOVE_TOP_COUNTER_Z_M;
        assert!((end.z - top).abs() < 0.002, "kettle bottom at {} m, stove top at {top} m", end.z);
    }

    #[test]
    fn the_kettle_stays_on_its_burner_through_the_kitchen_solves() {
        for task in ["microwave", "knob", "switch", "cabinet"] {
            let mut env = make_env(task, &EnvConfig::without_render(), None).unwrap();
            env.reset(0).unwrap();
            let mut policy = env.scripted_policy();
            let (start, _) = kettle_pose(&env);
            let mut worst = (0.0f32, 1.0f32);
            let (mut solved, mut steps) = (false, 0);
            for _ in 0..env.episode_steps() {
                let step = env.step(&policy.act(&env.privileged()).unwrap()).unwrap();
                solved |= step.info.success;
                steps += 1;
                track(&env, start, &mut worst);
                if step.done() {
                    break;
                }
            }
            eprintln!(
                "kettle through the {task} solve ({steps} steps): moved at most {:.3} mm, lowest up.z {:.6}",
                1e3 * worst.0,
                worst.1
            );
            assert!(solved, "the scripted {task} solve succeeds");
            assert!(worst.0 < 0.005, "{task}: the kettle moved {:.2} mm", 1e3 * worst.0);
            assert!(worst.1 > 0.999, "{task}: the kettle tipped (up.z {})", worst.1);
        }
    }

    #[test]
    fn a_nan_velocity_ends_the_episode_with_a_flag() {
        let mut env = make_env("switch", &EnvConfig::without_render(), None).unwrap();
        env.reset(3).unwrap();
        let world = env.world_mut_for_test();
        let (handle, _) = world.bodies.iter().find(|(_, rb)| rb.is_dynamic()).unwrap();
        world.bodies[handle].set_linvel(Vec3::splat(f32::NAN), true);
        let step = env.step(&Action::new(vec![0.0; 4])).unwrap();
        assert!(step.info.physics_blowup);
        assert!(step.truncated && !step.terminated);
        assert_eq!(step.reward, 0.0);
        assert!(step.obs.ee_pos.iter().all(|v| v.is_finite()));
        // The env stays ended until reset, then runs again.
        assert!(
            env.step(&Action::new(vec![0.0; 4]))
                .unwrap()
                .info
                .physics_blowup
        );
        env.reset(3).unwrap();
        assert!(
            !env.step(&Action::new(vec![0.0; 4]))
                .unwrap()
                .info
                .physics_blowup
        );
    }

    #[test]
    fn a_blown_up_dense_step_pays_nothing_and_reads_no_progress() {
        let cfg = EnvConfig {
            shaping: Shaping::Dense,
            ..EnvConfig::without_render()
        };
        let mut env = make_env("lift", &cfg, None).unwrap();
        env.reset(3).unwrap();
        assert!(env.measures().object_distance_m.is_finite());
        let world = env.world_mut_for_test();
        let (handle, _) = world.bodies.iter().find(|(_, rb)| rb.is_dynamic()).unwrap();
        world.bodies[handle].set_linvel(Vec3::splat(f32::NAN), true);
        let step = env.step(&Action::new(vec![0.0; 4])).unwrap();
        assert!(step.info.physics_blowup);
        assert_eq!(step.reward, 0.0);
        assert_eq!(env.measures(), ExplorationMeasures::BLOWN_UP);
    }

    #[test]
    fn the_simulated_arm_matches_the_analytic_kinematics() {
        for task in ["microwave", "lift"] {
            let mut env = make_env(task, &EnvConfig::without_render(), None).unwrap();
            env.reset(5).unwrap();
            for k in 0..15 {
                let a = [0.6 * (k as f32 * 0.7).sin(), 0.5, -0.4, 0.0];
                env.step(&Action::new(a.to_vec())).unwrap();
            }
            let (world, franka) = (&env.episode.tw.world, &env.episode.tw.franka);
            let fk = franka.kinematics.forward(&franka.joint_positions(world));
            let sim = franka.link7_pose(world);
            let analytic = fk.links[6];
            assert!(
                (sim.translation.as_dvec3() - analytic.translation).length() < 1e-4,
                "{task}: link 7 position differs"
            );
            let z_sim = sim.rotation * Vec3::Z;
            assert!(
                (z_sim.as_dvec3() - analytic.matrix3.z_axis).length() < 1e-4,
                "{task}: link 7 orientation differs"
            );
        }
    }

    #[test]
    fn the_wrist_camera_sits_where_the_kitchen_puts_eye_in_hand() {
        // Derived from the kitchen XML with PSL's `eye_in_hand` at init_qpos: camera at
        // (-0.441, 0.013, 2.069), optical axis (0.073, 0.996, 0.052), image up ~ world +z.
        let cfg = EnvConfig {
            joint_noise_rad: 0.0,
            ..EnvConfig::without_render()
        };
        let mut env = make_env("switch", &cfg, None).unwrap();
        env.reset(0).unwrap();
        let (world, franka) = (&env.episode.tw.world, &env.episode.tw.franka);
        let camera = crate::snapshot::wrist_camera(world, franka, &env.cfg.camera);
        let pose = camera.world_from_camera;
        assert!(
            (Vec3::from(pose.translation) - Vec3::new(-0.441, 0.013, 2.069)).length() < 3e-3,
            "{:?}",
            pose.translation
        );
        let axis = pose.transform_vector3(Vec3::NEG_Z);
        // Joint 2 is clamped 15 mrad into the standard limit (kitchen_init_q_standard), which
        // tilts the axis by about 1 degree.
        assert!(
            (axis - Vec3::new(0.073, 0.996, 0.052)).length() < 0.02,
            "{axis}"
        );
        assert!(pose.transform_vector3(Vec3::Y).z > 0.99);
        assert_eq!(camera.fovy_deg, 75.0);
    }

    #[test]
    fn step_before_reset_is_an_error() {
        let mut env = make_env("lift", &EnvConfig::without_render(), None).unwrap();
        let err = env
            .step(&Action::new(vec![0.0; 4]))
            .unwrap_err()
            .to_string();
        assert!(err.contains("call reset(seed) first"), "{err}");
    }
}
