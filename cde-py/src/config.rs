//! Env kwargs (a JSON object built from Python keyword arguments) to a checked [`EnvConfig`].
//!
//! Every field of `cde_envs::EnvConfig` is a kwarg under its own name (`episode_steps`,
//! `shaping`, `reward`, `terminate_on_success`, `camera={"fovy_deg": 60}`,
//! `randomize={"enabled": true, "camera_jitter_mm": 5}`, ...), plus one
//! shorthand: `image_size = N` sets the camera to `N x N`. A `None` value leaves the field at its
//! default; an unknown name or a wrong type is an error naming it and the valid fields.

use cde_envs::EnvConfig;
use serde_json::{Map, Value};

use crate::error::{Error, Result};

/// Parses env kwargs, given as a JSON object, into an [`EnvConfig`].
///
/// # Errors
///
/// [`Error::Kwargs`] when the text is not a JSON object, a name is not a config field, a value
/// has the wrong type, or `image_size` is not a positive integer or conflicts with `camera`.
pub fn env_config(kwargs_json: &str) -> Result<EnvConfig> {
    let value: Value = serde_json::from_str(kwargs_json).map_err(|e| Error::Kwargs {
        message: format!("not a JSON object: {e}"),
    })?;
    let Value::Object(mut kwargs) = value else {
        return Err(Error::Kwargs {
            message: format!("expected an object of keyword arguments, got {value}"),
        });
    };
    // `None` from Python means "the default": drop it, so non-optional fields keep theirs.
    kwargs.retain(|_, v| !v.is_null());
    if let Some(size) = kwargs.remove("image_size") {
        apply_image_size(&mut kwargs, &size)?;
    }
    serde_json::from_value(Value::Object(kwargs)).map_err(|e| Error::Kwargs {
        message: format!("{e} (every field of cde_envs::EnvConfig is a kwarg, plus image_size)"),
    })
}

fn apply_image_size(kwargs: &mut Map<String, Value>, size: &Value) -> Result<()> {
    let pixels = size
        .as_u64()
        .filter(|&n| (1..=4096).contains(&n))
        .ok_or_else(|| Error::Kwargs {
            message: format!(
                "image_size must be an integer in 1..=4096 (pixels per side), got {size}"
            ),
        })?;
    let camera = kwargs
        .entry("camera")
        .or_insert_with(|| Value::Object(Map::new()));
    let Value::Object(camera) = camera else {
        return Err(Error::Kwargs {
            message: format!("camera must be a dict of camera fields, got {camera}"),
        });
    };
    for side in ["width", "height"] {
        if let Some(given) = camera.get(side)
            && given.as_u64() != Some(pixels)
        {
            return Err(Error::Kwargs {
                message: format!(
                    "image_size = {pixels} conflicts with camera.{side} = {given}; give one of them"
                ),
            });
        }
        camera.insert(side.into(), Value::from(pixels));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use cde_envs::Shaping;

    #[test]
    fn kwargs_set_config_fields_and_none_keeps_defaults() {
        let cfg = env_config(
            r#"{"episode_steps": 50, "shaping": "dense", "reward": null, "image_size": 64}"#,
        )
        .unwrap();
        assert_eq!(cfg.episode_steps, Some(50));
        assert_eq!(cfg.shaping, Shaping::Dense);
        assert_eq!(cfg.reward, EnvConfig::default().reward);
        assert_eq!((cfg.camera.width, cfg.camera.height), (64, 64));
        assert_eq!(cfg.camera.fovy_deg, EnvConfig::default().camera.fovy_deg);
        assert_eq!(env_config("{}").unwrap(), EnvConfig::default());
    }

    #[test]
    fn nested_camera_fields_merge_with_image_size() {
        let cfg = env_config(r#"{"image_size": 32, "camera": {"fovy_deg": 60.0}}"#).unwrap();
        assert_eq!(
            (cfg.camera.width, cfg.camera.height, cfg.camera.fovy_deg),
            (32, 32, 60.0)
        );
    }

    #[test]
    fn nested_randomize_fields_reach_the_config() {
        let cfg =
            env_config(r#"{"randomize": {"enabled": true, "camera_jitter_deg": 1.5}}"#).unwrap();
        assert!(cfg.randomize.enabled);
        assert_eq!(cfg.randomize.camera_jitter_deg, 1.5);
        let defaults = cde_envs::RandomizeConfig::default();
        assert_eq!(cfg.randomize.hue_jitter_deg, defaults.hue_jitter_deg);
        let err = env_config(r#"{"randomize": {"enabled": true, "jitter": 1}}"#)
            .unwrap_err()
            .to_string();
        assert!(err.contains("unknown field `jitter`"), "{err}");
    }

    #[test]
    fn bad_kwargs_name_the_field() {
        let err = env_config(r#"{"episode_length": 10}"#)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("unknown field `episode_length`") && err.contains("episode_steps"),
            "{err}"
        );
        let err = env_config(r#"{"shaping": "shaped"}"#)
            .unwrap_err()
            .to_string();
        assert!(err.contains("shaped") && err.contains("dense"), "{err}");
        let err = env_config(r#"{"image_size": 0}"#).unwrap_err().to_string();
        assert!(
            err.contains("image_size must be an integer in 1..=4096"),
            "{err}"
        );
        let err = env_config(r#"{"image_size": 64, "camera": {"width": 84}}"#)
            .unwrap_err()
            .to_string();
        assert!(err.contains("conflicts with camera.width"), "{err}");
        assert!(
            env_config("[1]")
                .unwrap_err()
                .to_string()
                .contains("expected an object")
        );
    }
}
