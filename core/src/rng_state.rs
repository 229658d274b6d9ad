//! A ChaCha8 stream as plain words, so checkpoints can continue it exactly (determinism across
//! `--resume`): 4 seed words, the stream id, and the 128-bit word position as (low, high).

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// The saved words have the wrong length.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("rng state: expected 7 words, found {found}")]
pub struct RngStateError {
    /// Words found.
    pub found: usize,
}

/// The words that rebuild `rng` exactly.
pub fn rng_words(rng: &ChaCha8Rng) -> Vec<u64> {
    let seed = rng.get_seed();
    let mut words: Vec<u64> = seed
        .chunks_exact(8)
        .map(|c| u64::from_le_bytes(c.try_into().expect("8-byte chunk")))
        .collect();
    let pos = rng.get_word_pos();
    words.extend([rng.get_stream(), pos as u64, (pos >> 64) as u64]);
    words
}

/// Rebuild a stream from [`rng_words`].
pub fn rng_from_words(words: &[u64]) -> Result<ChaCha8Rng, RngStateError> {
    let [s0, s1, s2, s3, stream, pos_lo, pos_hi] = words[..] else {
        return Err(RngStateError { found: words.len() });
    };
    let mut seed = [0u8; 32];
    for (chunk, w) in seed.chunks_exact_mut(8).zip([s0, s1, s2, s3]) {
        chunk.copy_from_slice(&w.to_le_bytes());
    }
    let mut rng = ChaCha8Rng::from_seed(seed);
    rng.set_stream(stream);
    rng.set_word_pos(u128::from(pos_lo) | (u128::from(pos_hi) << 64));
    Ok(rng)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngCore, SeedableRng};

    #[test]
    fn rng_words_resume_the_same_sequence() {
        let mut rng = ChaCha8Rng::seed_from_u64(42);
        rng.set_stream(3);
        for _ in 0..37 {
            rng.next_u32();
        }
        let words = rng_words(&rng);
        let mut back = rng_from_words(&words).unwrap();
        let expected: Vec<u64> = (0..5).map(|_| rng.next_u64()).collect();
        let got: Vec<u64> = (0..5).map(|_| back.next_u64()).collect();
        assert_eq!(got, expected);
        assert_eq!(rng_from_words(&words[..3]).unwrap_err().found, 3);
    }
}
