//! Helpers the unit tests share: reading a tensor back, and comparing hand-written gradients with
//! Burn's autodiff parameter by parameter.

use burn::module::{Module, ModuleVisitor, Param, ParamId};
use burn::optim::GradientsParams;
use burn::tensor::{Device, Tensor};

/// The devices the two implementations of the conv kernels run on: flex (cde-agents' own CPU
/// kernels) and, with the `wgpu` feature, wgpu (Burn's tensor ops; lavapipe in CI).
pub(crate) fn devices_under_test() -> Vec<Device> {
    let mut devices = vec![Device::flex()];
    #[cfg(feature = "wgpu")]
    devices.push(crate::burn_device(cde_core::DeviceKind::Wgpu).unwrap());
    devices
}

/// A float tensor's values on the host.
pub(crate) fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().try_to_vec().unwrap()
}

/// Asserts `got` is within `1e-4` of `expected`, relative to `expected`'s largest magnitude.
pub(crate) fn assert_close_scaled(what: &str, expected: &[f32], got: &[f32]) {
    assert_eq!(expected.len(), got.len(), "{what}: lengths differ");
    let scale = expected.iter().fold(0f32, |m, v| m.max(v.abs())).max(1e-6);
    for (a, b) in expected.iter().zip(got) {
        assert!((a - b).abs() <= 1e-4 * scale, "{what}: autodiff {a} vs hand-written {b}");
    }
}

/// Removes every parameter of `module` from both gradient sets, asserting each pair close with
/// [`assert_close_scaled`] and that neither set holds a gradient the module has no parameter for.
pub(crate) fn assert_gradients_match(what: &str, module: &impl Module, expected: &mut GradientsParams, got: &mut GradientsParams) {
    let mut ids = ParamIds(Vec::new());
    module.visit(&mut ids);
    for (id, dims) in ids.0 {
        let (e, g) = match dims {
            4 => (values(expected.remove::<4>(id).unwrap()), values(got.remove::<4>(id).unwrap())),
            2 => (values(expected.remove::<2>(id).unwrap()), values(got.remove::<2>(id).unwrap())),
            _ => (values(expected.remove::<1>(id).unwrap()), values(got.remove::<1>(id).unwrap())),
        };
        assert_close_scaled(&format!("{what}, {dims}-d parameter"), &e, &g);
    }
    assert!(got.is_empty() && expected.is_empty(), "{what}: a parameter gradient is missing or extra");
}

struct ParamIds(Vec<(ParamId, usize)>);

impl ModuleVisitor for ParamIds {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        self.0.push((param.id, D));
    }
}
