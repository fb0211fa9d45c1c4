//! The same code on the GPU device: a few updates of a small config on wgpu (lavapipe in CI)
//! give the losses flex gives, within float tolerance. Initial weights and all random draws come
//! from the agent's CPU streams, so both devices start from identical networks.

use cde_agents::{Agent, DeviceKind, Method, burn_device, names};

use crate::common::{random_batch, random_observation, small_config};

/// Relative tolerance between the two devices (summation order differs; 3 Adam steps amplify it).
const TOLERANCE: f64 = 2e-3;

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= TOLERANCE * a.abs().max(b.abs()).max(1e-2)
}

#[test]
#[cfg(feature = "wgpu")]
fn wgpu_matches_flex() {
    let config = small_config(Method::Cde);
    let flex = burn_device(DeviceKind::Flex).unwrap();
    let gpu = burn_device(DeviceKind::Wgpu).unwrap();
    let mut on_flex = Agent::new(config.clone(), &flex, 21).unwrap();
    let mut on_gpu = Agent::new(config.clone(), &gpu, 21).unwrap();
    let (obs, masks) = random_observation(&config, 3);
    let a = on_flex.act(&obs, Some(&masks), None, 1_000, true).unwrap();
    let b = on_gpu.act(&obs, Some(&masks), None, 1_000, true).unwrap();
    for (x, y) in a.iter().zip(&b) {
        assert!((x - y).abs() < 1e-4, "initial actions differ: {a:?} vs {b:?}");
    }
    for i in 0..3 {
        let batch = random_batch(&config, 8, i);
        let m_flex = on_flex.update(&batch, 100 + i).unwrap();
        let m_gpu = on_gpu.update(&batch, 100 + i).unwrap();
        for name in [names::CRITIC_LOSS, names::ACTOR_LOSS, names::CDE_RECONS_LOSS, names::CRITIC_TARGET_Q] {
            let (x, y) = (m_flex.get(name).unwrap(), m_gpu.get(name).unwrap());
            assert!(close(x, y), "update {i}: {name} is {x} on flex but {y} on wgpu");
        }
    }
}
