//! The checks at the agent's boundary: every buffer a caller passes has the config's sizes, and
//! the masks or clean counts a method reads are there, each error naming the field and the fix.

use cde_core::Batch;

use crate::config::{AgentConfig, GateSource};
use crate::error::{Error, Result};

/// `count` stacked observations `[N, 3K, H, W]` and, when given, their masks `[N, K, C, H, W]`.
pub(crate) fn check_observations(config: &AgentConfig, frames: &[u8], masks: Option<&[u8]>, count: usize) -> Result<()> {
    let plane = config.image_size * config.image_size;
    let per_obs = 3 * config.frame_stack * plane;
    if count == 0 || frames.len() != count * per_obs {
        return Err(Error::shape(
            "observation",
            format!(
                "expected {count} x [3K={}, {s}, {s}] = {} bytes, got {}",
                3 * config.frame_stack,
                count * per_obs,
                frames.len(),
                s = config.image_size
            ),
        ));
    }
    if let Some(masks) = masks {
        let per_masks = config.frame_stack * config.num_concepts * plane;
        if masks.len() != count * per_masks {
            return Err(Error::shape(
                "masks",
                format!(
                    "expected {count} x [K={}, C={}, {s}, {s}] = {} bytes, got {}",
                    config.frame_stack,
                    config.num_concepts,
                    count * per_masks,
                    masks.len(),
                    s = config.image_size
                ),
            ));
        }
    }
    Ok(())
}

/// A replay batch against the config, with the counts gate `gate` (the training gate source,
/// `None` without a concept head) reads.
pub(crate) fn check_batch(config: &AgentConfig, gate: Option<GateSource>, batch: &Batch) -> Result<()> {
    let c = config;
    let mismatch = |what: &str, got: usize, want: usize, field: &str| {
        Error::shape("batch", format!("{what} is {got} but the agent's `{field}` is {want}"))
    };
    if batch.batch_size == 0 {
        return Err(Error::shape("batch", "is empty".to_owned()));
    }
    if batch.frame_stack != c.frame_stack {
        return Err(mismatch("frame_stack", batch.frame_stack, c.frame_stack, "frame_stack"));
    }
    if batch.height != c.image_size || batch.width != c.image_size {
        return Err(Error::shape(
            "batch",
            format!("frames are {}x{} but the agent's `image_size` is {}", batch.width, batch.height, c.image_size),
        ));
    }
    if batch.action_dim != c.action_dim {
        return Err(mismatch("action_dim", batch.action_dim, c.action_dim, "action_dim"));
    }
    if c.method.uses_masks() && batch.num_concepts != c.num_concepts {
        return Err(mismatch("num_concepts", batch.num_concepts, c.num_concepts, "num_concepts"));
    }
    let b = batch.batch_size;
    let plane = c.image_size * c.image_size;
    let expect = |what: &'static str, got: usize, want: usize| {
        if got == want { Ok(()) } else { Err(Error::shape(what, format!("expected {want} values, got {got}"))) }
    };
    expect("batch.obs", batch.obs.len(), b * 3 * c.frame_stack * plane)?;
    expect("batch.next_obs", batch.next_obs.len(), b * 3 * c.frame_stack * plane)?;
    expect("batch.action", batch.action.len(), b * c.action_dim)?;
    expect("batch.reward", batch.reward.len(), b)?;
    expect("batch.intrinsic_reward", batch.intrinsic_reward.len(), b)?;
    expect("batch.discount", batch.discount.len(), b)?;
    if c.method.uses_masks() {
        let masks = b * c.frame_stack * c.num_concepts * plane;
        expect("batch.obs_masks", batch.obs_masks.len(), masks)?;
        expect("batch.next_obs_masks", batch.next_obs_masks.len(), masks)?;
    }
    if gate == Some(GateSource::Clean) {
        if batch.obs_clean_counts.is_empty() || batch.next_obs_clean_counts.is_empty() {
            return Err(Error::CleanCountsRequired {
                method: c.method.to_string(),
                why: "the batch has no obs_clean_counts / next_obs_clean_counts",
                fix: "cde.gate_source_train = \"given\"",
            });
        }
        expect("batch.obs_clean_counts", batch.obs_clean_counts.len(), b * c.num_concepts)?;
        expect("batch.next_obs_clean_counts", batch.next_obs_clean_counts.len(), b * c.num_concepts)?;
    }
    if gate == Some(GateSource::Given) {
        // Counted on the unshifted frames by the replay (`ReplayBuffer::sample` fills them).
        expect("batch.obs_given_counts", batch.obs_given_counts.len(), b * c.num_concepts)?;
        expect("batch.next_obs_given_counts", batch.next_obs_given_counts.len(), b * c.num_concepts)?;
    }
    Ok(())
}

/// The inputs of acting with gate `source` in `eval_mode`: the clean counts' length, and masks or
/// clean counts present where the method reads them.
pub(crate) fn check_acting_inputs(
    config: &AgentConfig,
    source: Option<GateSource>,
    masks: Option<&[u8]>,
    clean_counts: Option<&[u32]>,
    count: usize,
    eval_mode: bool,
) -> Result<()> {
    if let Some(counts) = clean_counts {
        let expected = count * config.num_concepts;
        if counts.len() != expected {
            return Err(Error::shape(
                "clean_counts",
                format!("expected {count} x [C={}] = {expected} counts, got {}", config.num_concepts, counts.len()),
            ));
        }
    }
    let components = config.method.components();
    if masks.is_none() {
        if components.mask_input {
            return Err(Error::MasksRequired {
                method: config.method.to_string(),
                why: "RGBM reads the masks as input channels",
                fix: "nothing: RGBM always needs a mask source",
            });
        }
        if source == Some(GateSource::Given) {
            return Err(Error::MasksRequired {
                method: config.method.to_string(),
                why: "the gate p comes from the given masks",
                fix: if eval_mode { "cde.gate_source_eval = \"predicted\"" } else { "cde.gate_source_train = \"predicted\"" },
            });
        }
    }
    if clean_counts.is_none() && source == Some(GateSource::Clean) {
        return Err(Error::CleanCountsRequired {
            method: config.method.to_string(),
            why: "the gate p counts the clean masks when acting",
            fix: if eval_mode { "cde.gate_source_eval = \"predicted\"" } else { "cde.gate_source_train = \"given\"" },
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Method;

    fn config(method: Method) -> AgentConfig {
        AgentConfig { method, image_size: 4, frame_stack: 2, num_concepts: 1, ..AgentConfig::default() }
    }

    #[test]
    fn errors_name_the_buffer_and_the_sizes_it_should_have() {
        let cde = config(Method::Cde);
        let error = check_observations(&cde, &[0; 95], None, 1).unwrap_err().to_string();
        assert!(error.contains("observation") && error.contains("96 bytes, got 95"), "{error}");
        let error = check_observations(&cde, &[0; 96], Some(&[0; 31]), 1).unwrap_err().to_string();
        assert!(error.contains("masks") && error.contains("32 bytes, got 31"), "{error}");
        assert!(check_observations(&cde, &[0; 192], Some(&[0; 64]), 2).is_ok());

        let error = check_batch(&cde, Some(GateSource::Given), &Batch::default()).unwrap_err().to_string();
        assert!(error.contains("empty"), "{error}");
    }

    #[test]
    fn acting_without_what_the_gate_reads_names_the_fix() {
        let cde = config(Method::Cde);
        let error = check_acting_inputs(&cde, Some(GateSource::Given), None, None, 1, false).unwrap_err().to_string();
        assert!(error.contains("gate_source_train = \"predicted\""), "{error}");
        let error = check_acting_inputs(&cde, Some(GateSource::Clean), None, None, 1, true).unwrap_err().to_string();
        assert!(error.contains("gate_source_eval = \"predicted\""), "{error}");
        let error = check_acting_inputs(&config(Method::Rgbm), None, None, None, 1, false).unwrap_err().to_string();
        assert!(error.contains("RGBM"), "{error}");
        assert!(check_acting_inputs(&config(Method::Rgb), None, None, None, 1, false).is_ok());
        let error = check_acting_inputs(&cde, Some(GateSource::Clean), None, Some(&[1, 2]), 1, false).unwrap_err().to_string();
        assert!(error.contains("clean_counts") && error.contains("got 2"), "{error}");
    }
}
