//! The random streams of an agent: ChaCha8 from the seed, one stream per purpose, so that adding
//! a component never shifts another's draws, and their exact positions go into checkpoints.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Stream ids of the agent's generators.
pub(crate) mod streams {
    /// Network initialisation (encoder, actor, critic, concept head, decoder).
    pub const INIT: u64 = 0;
    /// Action noise and uniform exploration in `act` and `update`.
    pub const NOISE: u64 = 1;
    /// The first exploration method; method `i` uses `EXPLORATION + i`.
    pub const EXPLORATION: u64 = 16;
}

/// A generator for `seed` on `stream`.
pub(crate) fn stream(seed: u64, stream: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(stream);
    rng
}

/// A generator's exact position, as JSON-friendly values.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct RngState {
    seed: Vec<u8>,
    stream: u64,
    /// The 128-bit word position, in decimal.
    word_pos: String,
}

impl RngState {
    /// Captures `rng`'s position.
    pub fn of(rng: &ChaCha8Rng) -> RngState {
        RngState { seed: rng.get_seed().to_vec(), stream: rng.get_stream(), word_pos: rng.get_word_pos().to_string() }
    }

    /// A generator at this position, or a message saying what is malformed.
    pub fn restore(&self) -> Result<ChaCha8Rng, String> {
        let seed: [u8; 32] =
            self.seed.as_slice().try_into().map_err(|_| format!("rng seed has {} bytes, expected 32", self.seed.len()))?;
        let word_pos: u128 = self.word_pos.parse().map_err(|_| format!("rng position `{}` is not a number", self.word_pos))?;
        let mut rng = ChaCha8Rng::from_seed(seed);
        rng.set_stream(self.stream);
        rng.set_word_pos(word_pos);
        Ok(rng)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    #[test]
    fn state_round_trips_mid_stream() {
        let mut rng = stream(9, streams::NOISE);
        let _: [u64; 3] = rng.random();
        let mut restored = RngState::of(&rng).restore().unwrap();
        assert_eq!(rng.random::<u64>(), restored.random::<u64>());
        assert_ne!(stream(9, 0).random::<u64>(), stream(9, 1).random::<u64>());
    }
}
