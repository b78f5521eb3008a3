//! Shared helpers of retroloc's end-to-end tests and benchmarks: rendering
//! sim scenes and running the detector on them.

use retroloc_core::detect::{DetectOutput, Detector, DetectorConfig, GrayFrame};
use retroloc_core::locate::{LocateOptions, PairOutcome, locate_pair};
use retroloc_core::pose::Solver;
use retroloc_sim::{RenderedPair, Scene};

/// A detector set up for a scene as a deployment would be: the scene's
/// camera and map.
pub fn detector_for(scene: &Scene) -> Detector {
    let mut d = Detector::new(DetectorConfig::default());
    d.set_camera(Some(&scene.camera));
    d.set_map(&scene.map);
    d
}

/// Runs the detector on a rendered pair.
pub fn detect<'d>(
    detector: &'d mut Detector,
    pair: &RenderedPair,
) -> retroloc_core::Result<&'d DetectOutput> {
    let (w, h) = (pair.width as usize, pair.height as usize);
    let on = GrayFrame::packed(&pair.on, w, h)?;
    let off = GrayFrame::packed(&pair.off, w, h)?;
    detector.detect(&on, &off)
}

/// [`locate_pair`] on one pair against the scene's own map and camera, each
/// pair on its own (no prior, no warm start), the map-guided search on or
/// off.
pub fn locate_in_scene(
    detector: &mut Detector,
    solver: &mut Solver,
    scene: &Scene,
    on: &GrayFrame<'_>,
    off: &GrayFrame<'_>,
    guided: bool,
) -> retroloc_core::Result<PairOutcome> {
    locate_pair(
        detector,
        solver,
        &scene.map,
        &scene.camera,
        on,
        off,
        &LocateOptions {
            guided,
            ..LocateOptions::ALONE
        },
    )
}

/// The sum of every byte of `bytes`, read as fast as this machine reads
/// memory: the floor the `pair_vga` benchmark sets beside the detector. On
/// x86-64 it is SSE2's `psadbw` (baseline there) summing 16 bytes an
/// instruction; the compiler does not find that form for a plain iterator
/// sum, whose widening adds take some five times as long as the reads and
/// so would set the floor by arithmetic, not by memory. Elsewhere it is
/// the iterator sum.
pub fn plain_read_sum(bytes: &[u8]) -> u64 {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::{
            __m128i, _mm_add_epi64, _mm_loadu_si128, _mm_sad_epu8, _mm_setzero_si128,
            _mm_storeu_si128,
        };
        let chunks = bytes.chunks_exact(16);
        let tail: u64 = chunks.remainder().iter().map(|&v| u64::from(v)).sum();
        let mut halves = [0u64; 2];
        // SAFETY: SSE2 is part of every x86-64 target; each load reads the
        // 16 bytes of one chunk and the store writes the 16 of `halves`,
        // both unaligned.
        #[allow(unsafe_code)]
        unsafe {
            let (zero, mut acc) = (_mm_setzero_si128(), _mm_setzero_si128());
            for chunk in chunks {
                let v = _mm_loadu_si128(chunk.as_ptr().cast::<__m128i>());
                acc = _mm_add_epi64(acc, _mm_sad_epu8(v, zero));
            }
            _mm_storeu_si128(halves.as_mut_ptr().cast::<__m128i>(), acc);
        }
        halves[0] + halves[1] + tail
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        bytes.iter().map(|&v| u64::from(v)).sum()
    }
}

#[cfg(test)]
mod tests {
    use super::plain_read_sum;

    #[test]
    fn the_plain_read_sums_every_byte_whatever_the_length() {
        for len in [0, 1, 15, 16, 17, 33, 640 * 480 + 7] {
            let bytes: Vec<u8> = (0..len).map(|i| (i * 7 % 256) as u8).collect();
            let expected: u64 = bytes.iter().map(|&v| u64::from(v)).sum();
            assert_eq!(plain_read_sum(&bytes), expected, "length {len}");
        }
        assert_eq!(plain_read_sum(&[255; 4096]), 255 * 4096);
    }
}
