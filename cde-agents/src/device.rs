//! The run-time choice of where the networks live: one code path for every device (Burn 0.22 has
//! no backend type parameter; a `Device` value picks the backend).

use burn::tensor::Device;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// The devices an agent can run on, as a config value or a `--device flex|wgpu` flag.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum DeviceChoice {
    /// Burn's pure-Rust CPU backend (SIMD + rayon). Always compiled in; deterministic for a seed.
    #[default]
    Flex,
    /// Burn's wgpu backend: Vulkan, Metal or DX12 on a GPU, or Mesa lavapipe on the CPU. Needs
    /// the `wgpu` cargo feature (on by default).
    Wgpu,
}

impl DeviceChoice {
    /// The name used on the command line.
    pub fn name(self) -> &'static str {
        match self {
            DeviceChoice::Flex => "flex",
            DeviceChoice::Wgpu => "wgpu",
        }
    }

    /// The Burn device (without autodiff; the agent adds it where it trains).
    pub fn device(self) -> Result<Device> {
        match self {
            DeviceChoice::Flex => Ok(Device::flex()),
            #[cfg(feature = "wgpu")]
            DeviceChoice::Wgpu => Ok(Device::wgpu(burn::tensor::DeviceKind::DefaultDevice)),
            #[cfg(not(feature = "wgpu"))]
            DeviceChoice::Wgpu => Err(Error::DeviceUnavailable {
                device: "wgpu".to_owned(),
                reason: "cde-agents was built without its `wgpu` feature".to_owned(),
            }),
        }
    }
}

impl std::fmt::Display for DeviceChoice {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for DeviceChoice {
    type Err = Error;

    fn from_str(text: &str) -> Result<DeviceChoice> {
        match text {
            "flex" | "cpu" => Ok(DeviceChoice::Flex),
            "wgpu" | "gpu" => Ok(DeviceChoice::Wgpu),
            other => Err(Error::DeviceUnavailable {
                device: other.to_owned(),
                reason: "unknown device; use `flex` (CPU) or `wgpu` (GPU, or lavapipe)".to_owned(),
            }),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_both_names() {
        assert_eq!("flex".parse::<DeviceChoice>().unwrap(), DeviceChoice::Flex);
        assert_eq!("wgpu".parse::<DeviceChoice>().unwrap(), DeviceChoice::Wgpu);
        let err = "cuda".parse::<DeviceChoice>().unwrap_err().to_string();
        assert!(err.contains("`flex`"), "{err}");
        assert!(!DeviceChoice::Flex.device().unwrap().is_autodiff());
    }
}
