//! The run-time choice of where the networks live: one code path for every device (Burn 0.22 has
//! no backend type parameter; a `Device` value picks the backend). The choice itself is
//! `cde_core::DeviceKind`, a plain name in the run config; this file turns it into a Burn device.

use burn::tensor::Device;
use cde_core::DeviceKind;

use crate::error::Result;
#[cfg(not(feature = "wgpu"))]
use crate::error::Error;

/// The Burn device for `kind` (without autodiff; the agent adds it where it trains): `flex` is
/// Burn's pure-Rust CPU backend (SIMD + rayon, always compiled in, deterministic for a seed),
/// `wgpu` Burn's wgpu backend (Vulkan, Metal or DX12 on a GPU, or Mesa lavapipe on the CPU).
///
/// ```
/// use cde_agents::{DeviceKind, burn_device};
///
/// let device = burn_device(DeviceKind::Flex)?;
/// assert!(!device.is_autodiff());
/// # Ok::<(), cde_agents::Error>(())
/// ```
///
/// # Errors
/// [`crate::Error::DeviceUnavailable`] for `wgpu` when cde-agents was built without its `wgpu`
/// cargo feature (on by default).
pub fn burn_device(kind: DeviceKind) -> Result<Device> {
    match kind {
        DeviceKind::Flex => Ok(Device::flex()),
        #[cfg(feature = "wgpu")]
        DeviceKind::Wgpu => Ok(Device::wgpu(burn::tensor::DeviceKind::DefaultDevice)),
        #[cfg(not(feature = "wgpu"))]
        DeviceKind::Wgpu => Err(Error::DeviceUnavailable {
            device: "wgpu".to_owned(),
            reason: "cde-agents was built without its `wgpu` feature".to_owned(),
        }),
    }
}

/// Whether `device` is flex, with or without autodiff: where cde-agents runs its own CPU kernels
/// (`cpu_conv`, the fused Adam step) instead of Burn's tensor ops.
pub(crate) fn on_flex(device: &Device) -> bool {
    device.clone().without_autodiff() == Device::flex()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flex_is_always_there() {
        assert!(!burn_device(DeviceKind::Flex).unwrap().is_autodiff());
        assert_eq!("wgpu".parse::<DeviceKind>().unwrap(), DeviceKind::Wgpu);
        #[cfg(not(feature = "wgpu"))]
        assert!(burn_device(DeviceKind::Wgpu).unwrap_err().to_string().contains("`wgpu` feature"));
    }
}

/// The instruction sets this CPU offers the CPU kernels' GEMMs, which pick their SIMD path at run
/// time: `x86_64+avx512f`, `x86_64+avx2+fma`, or the architecture. Two CPUs of one level round
/// alike; across levels a run's numbers may differ in their last bits (the fingerprint tests and
/// benchmark reports name it).
pub fn simd_level() -> &'static str {
    #[cfg(target_arch = "x86_64")]
    {
        if is_x86_feature_detected!("avx512f") {
            return "x86_64+avx512f";
        }
        if is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma") {
            return "x86_64+avx2+fma";
        }
    }
    std::env::consts::ARCH
}
