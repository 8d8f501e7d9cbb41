//! The optimizer's random stream: ChaCha8 with its position, serialized exactly (seed, stream and
//! word position), so that a resumed study draws the same numbers as an uninterrupted one.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Serializable ChaCha8 generator.
#[derive(Clone, Debug)]
pub(crate) struct StudyRng(pub(crate) ChaCha8Rng);

#[derive(Serialize, Deserialize)]
struct RngState {
    /// 32-byte key as 64 hex digits.
    seed: String,
    stream: u64,
    /// Word position (u128) split in two u64 halves so any serde format carries it.
    word_pos_hi: u64,
    word_pos_lo: u64,
}

impl StudyRng {
    pub(crate) fn seed_from_u64(seed: u64) -> Self {
        Self(ChaCha8Rng::seed_from_u64(seed))
    }
}

impl PartialEq for StudyRng {
    fn eq(&self, other: &Self) -> bool {
        self.0 == other.0
    }
}

impl Serialize for StudyRng {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let seed: String = self.0.get_seed().iter().map(|b| format!("{b:02x}")).collect();
        let pos = self.0.get_word_pos();
        RngState {
            seed,
            stream: self.0.get_stream(),
            word_pos_hi: (pos >> 64) as u64,
            word_pos_lo: pos as u64,
        }
        .serialize(s)
    }
}

impl<'de> Deserialize<'de> for StudyRng {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        use serde::de::Error;
        let st = RngState::deserialize(d)?;
        if st.seed.len() != 64 || !st.seed.is_ascii() {
            return Err(D::Error::custom("rng.seed: expected 64 hex digits"));
        }
        let mut seed = [0u8; 32];
        for (i, b) in seed.iter_mut().enumerate() {
            *b = u8::from_str_radix(&st.seed[2 * i..2 * i + 2], 16)
                .map_err(|_| D::Error::custom("rng.seed: expected 64 hex digits"))?;
        }
        let mut rng = ChaCha8Rng::from_seed(seed);
        rng.set_stream(st.stream);
        rng.set_word_pos(((st.word_pos_hi as u128) << 64) | st.word_pos_lo as u128);
        Ok(Self(rng))
    }
}
