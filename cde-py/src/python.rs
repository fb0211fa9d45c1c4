//! The PyO3 module `cde_rs._native` (feature `python`): thin classes over [`EnvSession`] and
//! [`VecSession`] that hand numpy-ready buffers to the Python package `cde_rs`, which builds the
//! Gymnasium envs on top. Every method releases the GIL while Rust steps or renders.

use std::sync::{Mutex, MutexGuard};

use pyo3::exceptions::{PyIndexError, PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyByteArray, PyDict};

use crate::arrays::{ObsArrays, StepArrays};
use crate::config::env_config;
use crate::error::{Error, ErrorKind};
use crate::session::{EnvSession, VecSession};

impl From<Error> for PyErr {
    fn from(err: Error) -> PyErr {
        let message = err.to_string();
        match err.kind() {
            ErrorKind::Value => PyValueError::new_err(message),
            ErrorKind::Index => PyIndexError::new_err(message),
            ErrorKind::Runtime => PyRuntimeError::new_err(message),
        }
    }
}

fn lock<T>(mutex: &Mutex<T>) -> MutexGuard<'_, T> {
    // A panic inside Rust already surfaced as a Python exception; the env itself is still whole.
    mutex
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner())
}

fn f32_bytes(values: &[f32]) -> Vec<u8> {
    values.iter().flat_map(|v| v.to_ne_bytes()).collect()
}

/// `{rgb, masks, ee_pos, success}`: bytearrays of the packed buffers (numpy's `frombuffer` wraps
/// them without a copy) and the shapes to give them.
fn obs_dict<'py>(py: Python<'py>, obs: &ObsArrays) -> PyResult<Bound<'py, PyDict>> {
    let dict = PyDict::new(py);
    dict.set_item("rgb", PyByteArray::new(py, &obs.rgb))?;
    dict.set_item("rgb_shape", obs.rgb_shape().to_vec())?;
    dict.set_item("masks", PyByteArray::new(py, &obs.masks))?;
    dict.set_item("masks_shape", obs.masks_shape().to_vec())?;
    dict.set_item("ee_pos", PyByteArray::new(py, &f32_bytes(&obs.ee_pos)))?;
    dict.set_item("success", obs.success.clone())?;
    Ok(dict)
}

fn step_dict<'py>(py: Python<'py>, step: &StepArrays) -> PyResult<Bound<'py, PyDict>> {
    let dict = obs_dict(py, &step.obs)?;
    dict.set_item("reward", step.reward.clone())?;
    dict.set_item("terminated", step.terminated.clone())?;
    dict.set_item("truncated", step.truncated.clone())?;
    dict.set_item("physics_blowup", step.physics_blowup.clone())?;
    Ok(dict)
}

fn privileged_dict<'py>(
    py: Python<'py>,
    state: &cde_envs::PrivilegedState,
) -> PyResult<Bound<'py, PyDict>> {
    let dict = PyDict::new(py);
    dict.set_item("task", state.task)?;
    dict.set_item("step", state.step)?;
    dict.set_item("tcp_m", state.tcp_m.to_array().to_vec())?;
    dict.set_item("tcp_target_m", state.tcp_target_m.to_array().to_vec())?;
    dict.set_item("finger_opening_m", state.finger_opening_m.to_vec())?;
    dict.set_item("arm_q_rad", state.arm_q_rad.to_vec())?;
    dict.set_item("object_q", state.object_q)?;
    dict.set_item(
        "object_position_m",
        state.object_position_m.to_array().to_vec(),
    )?;
    dict.set_item("grasp_point_m", state.grasp_point_m.to_array().to_vec())?;
    dict.set_item("success", state.success)?;
    dict.set_item("succeeded", state.succeeded)?;
    Ok(dict)
}

/// One task env (the Rust side of `cde_rs.CdeEnv`).
#[pyclass(name = "NativeEnv", module = "cde_rs._native", frozen)]
struct NativeEnv {
    session: Mutex<EnvSession>,
}

#[pymethods]
impl NativeEnv {
    /// Builds the env of `task` (`microwave`, `knob`, `switch`, `cabinet`, `lift`) from env kwargs
    /// given as a JSON object.
    #[new]
    fn new(py: Python<'_>, task: &str, kwargs_json: &str) -> PyResult<Self> {
        let cfg = env_config(kwargs_json)?;
        let session = py.detach(|| EnvSession::new(task, &cfg))?;
        Ok(NativeEnv {
            session: Mutex::new(session),
        })
    }

    /// Concept names, one mask each.
    #[getter]
    fn concepts(&self) -> Vec<String> {
        cde_core::Env::concepts(lock(&self.session).env()).to_vec()
    }

    /// Object ids behind each concept's mask.
    #[getter]
    fn concept_object_ids(&self) -> Vec<Vec<u16>> {
        lock(&self.session).env().concept_object_ids().to_vec()
    }

    /// The task's natural-language description.
    #[getter]
    fn description(&self) -> &'static str {
        lock(&self.session).env().spec().description
    }

    /// Steps per episode before truncation.
    #[getter]
    fn episode_steps(&self) -> u32 {
        lock(&self.session).env().episode_steps()
    }

    /// Control period of one step (s).
    #[getter]
    fn control_period_s(&self) -> f32 {
        lock(&self.session).env().control_period_s()
    }

    /// Frame `(height, width)` in pixels.
    #[getter]
    fn image_size(&self) -> (u32, u32) {
        lock(&self.session).image_size()
    }

    /// Starts an episode from `seed`; returns the observation dict.
    fn reset<'py>(&self, py: Python<'py>, seed: u64) -> PyResult<Bound<'py, PyDict>> {
        let obs = py.detach(|| lock(&self.session).reset(seed))?;
        obs_dict(py, &obs)
    }

    /// Advances one step with `action` (4 floats); returns the step dict.
    fn step<'py>(&self, py: Python<'py>, action: Vec<f32>) -> PyResult<Bound<'py, PyDict>> {
        let step = py.detach(|| lock(&self.session).step(&action))?;
        step_dict(py, &step)
    }

    /// The scripted reference policy's action for the current state.
    fn scripted_action(&self, py: Python<'_>) -> PyResult<Vec<f32>> {
        Ok(py.detach(|| lock(&self.session).scripted_action())?)
    }

    /// Ground truth of the current state (never part of an observation).
    fn privileged<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let state = lock(&self.session).env().privileged();
        privileged_dict(py, &state)
    }

    /// The current state drawn again: `(rgb bytes [H, W, 3], id bytes [H, W] of native-endian
    /// u16)`, or `None` without rendering.
    fn id_frame<'py>(
        &self,
        py: Python<'py>,
    ) -> PyResult<Option<(Bound<'py, PyByteArray>, Bound<'py, PyByteArray>)>> {
        let frame = py.detach(|| lock(&self.session).id_frame())?;
        Ok(frame.map(|(rgb, ids)| {
            let ids: Vec<u8> = ids.iter().flat_map(|id| id.to_ne_bytes()).collect();
            (PyByteArray::new(py, &rgb), PyByteArray::new(py, &ids))
        }))
    }
}

/// N envs of one task in one `BatchEnv` (the Rust side of `cde_rs.CdeVectorEnv`).
#[pyclass(name = "NativeVecEnv", module = "cde_rs._native", frozen)]
struct NativeVecEnv {
    session: Mutex<VecSession>,
}

#[pymethods]
impl NativeVecEnv {
    /// Builds `num_envs` envs of `task` from env kwargs given as a JSON object.
    #[new]
    fn new(py: Python<'_>, task: &str, kwargs_json: &str, num_envs: usize) -> PyResult<Self> {
        let cfg = env_config(kwargs_json)?;
        let session = py.detach(|| VecSession::new(task, &cfg, num_envs))?;
        Ok(NativeVecEnv {
            session: Mutex::new(session),
        })
    }

    /// Number of envs.
    #[getter]
    fn num_envs(&self) -> usize {
        lock(&self.session).num_envs()
    }

    /// Frame `(height, width)` in pixels.
    #[getter]
    fn image_size(&self) -> (u32, u32) {
        lock(&self.session).image_size()
    }

    /// Concept names, one mask each.
    #[getter]
    fn concepts(&self) -> PyResult<Vec<String>> {
        Ok(cde_core::Env::concepts(lock(&self.session).env(0)?).to_vec())
    }

    /// Steps per episode before truncation.
    #[getter]
    fn episode_steps(&self) -> PyResult<u32> {
        Ok(lock(&self.session).env(0)?.episode_steps())
    }

    /// Control period of one step (s).
    #[getter]
    fn control_period_s(&self) -> PyResult<f32> {
        Ok(lock(&self.session).env(0)?.control_period_s())
    }

    /// Resets the envs given a seed (`None` keeps an env as it is); returns every env's
    /// observation.
    fn reset<'py>(&self, py: Python<'py>, seeds: Vec<Option<u64>>) -> PyResult<Bound<'py, PyDict>> {
        let obs = py.detach(|| lock(&self.session).reset(&seeds))?;
        obs_dict(py, &obs)
    }

    /// Steps every env with its row of `actions` (flat, row-major), except those given a reset
    /// seed, which are reset instead (next-step autoreset).
    fn step<'py>(
        &self,
        py: Python<'py>,
        actions: Vec<f32>,
        reset_seeds: Vec<Option<u64>>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let step = py.detach(|| lock(&self.session).step(&actions, &reset_seeds))?;
        step_dict(py, &step)
    }

    /// Every env's scripted action, flat `[num_envs * 4]`.
    fn scripted_actions(&self, py: Python<'_>) -> PyResult<Vec<f32>> {
        Ok(py.detach(|| lock(&self.session).scripted_actions())?)
    }

    /// Ground truth of env `index`.
    fn privileged<'py>(&self, py: Python<'py>, index: usize) -> PyResult<Bound<'py, PyDict>> {
        let state = lock(&self.session).privileged(index)?;
        privileged_dict(py, &state)
    }
}

/// The Rust side of the `cde_rs` package.
#[pymodule]
fn _native(module: &Bound<'_, PyModule>) -> PyResult<()> {
    module.add_class::<NativeEnv>()?;
    module.add_class::<NativeVecEnv>()?;
    module.add(
        "TASKS",
        cde_core::TaskSpec::all()
            .iter()
            .map(|t| t.id)
            .collect::<Vec<_>>(),
    )?;
    Ok(())
}
