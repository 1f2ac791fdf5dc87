//! The int8 engine's inner loop, `acc[o] += Σ_k d[k] · W[row[k]][o]`, for each instruction set.
//!
//! Every variant is exact integer arithmetic on the same products, so all give bit-identical
//! accumulators (the bias bound of `docs/models.md` keeps every partial sum inside `i32`, in
//! any order). The fast ones multiply two weight rows at once with a pairwise multiply-add
//! (`pmaddwd`: two `i16` products summed into one `i32` lane) and keep a block of
//! accumulators in registers over all rows, instead of loading and storing every accumulator
//! once per row as the portable loop does.
//!
//! Which one runs: [`Kernel::best`] — AVX2 when the CPU has it (`crate::cpu`: detected at run
//! time without std, so the firmware and the host pick alike), SSE2 on any other x86-64 (it is
//! part of the baseline), NEON on aarch64 (also part of its baseline), the portable loop
//! elsewhere. [`Kernel::available`] lists those this
//! CPU can run, for the tests and benchmarks that force each in turn.

use super::format::read_i32;

/// One implementation of the inner loop.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum Kernel {
    /// Plain Rust, one row at a time (auto-vectorised where the compiler can).
    Portable,
    /// x86-64 SSE2: 16 outputs by 2 rows per step (then 8, for the end of a layer).
    Sse2,
    /// x86-64 AVX2: 32 outputs by 2 rows per step.
    Avx2,
    /// aarch64 NEON: 16 outputs (then 8) per row with widening multiply-accumulates (`SMLAL`).
    Neon,
}

impl Kernel {
    /// The fastest kernel this build can run here.
    pub fn best() -> Kernel {
        Kernel::available()
            .into_iter()
            .flatten()
            .last()
            .unwrap_or(Kernel::Portable)
    }

    /// The kernels this build can run on this CPU, slowest first.
    pub fn available() -> [Option<Kernel>; 4] {
        [
            Some(Kernel::Portable),
            cfg!(target_arch = "x86_64").then_some(Kernel::Sse2),
            crate::cpu::avx2().then_some(Kernel::Avx2),
            cfg!(target_arch = "aarch64").then_some(Kernel::Neon),
        ]
    }

    /// The kernel's name, for reports and benchmarks.
    pub fn name(self) -> &'static str {
        match self {
            Kernel::Portable => "portable",
            Kernel::Sse2 => "sse2",
            Kernel::Avx2 => "avx2",
            Kernel::Neon => "neon",
        }
    }
}

/// `acc[o] = requantize(acc[o], M[o], S[o], zero_point)` ([`quant::requantize`]) for every
/// `o`, with `multipliers` and `shifts` the layer's little-endian `i32`s. AVX2 does 8 at a time
/// while the shifts are right shifts and no multiplier is `i32::MIN` (the shapes every
/// converted model has); the rest runs one at a time. Bit-identical either way.
///
/// [`quant::requantize`]: super::quant::requantize
pub(crate) fn requantize_all(
    kernel: Kernel,
    acc: &mut [i32],
    multipliers: &[u8],
    shifts: &[u8],
    zero_point: i32,
) {
    #[cfg(target_arch = "x86_64")]
    let done =
        if kernel == Kernel::Avx2 && crate::cpu::avx2() && zero_point.unsigned_abs() < 1 << 24 {
            let n = acc.len().min(multipliers.len() / 4).min(shifts.len() / 4);
            x86::requantize_avx2(&mut acc[..n], multipliers, shifts, zero_point)
        } else {
            0
        };
    #[cfg(not(target_arch = "x86_64"))]
    let done = 0;
    let _ = kernel;
    for (o, v) in acc.iter_mut().enumerate().skip(done) {
        let (m, s) = (read_i32(multipliers, o), read_i32(shifts, o));
        *v = super::quant::requantize(*v, m, s, zero_point) as i32;
    }
}

/// `acc[o] += d · s[o]` (the CNN's per-row sum over patterns, whose sums `s` need all 32
/// bits). Plain Rust, compiled for AVX2's 32-bit multiplies where that kernel runs; SSE2 has
/// none, so it runs the portable loop.
pub(crate) fn add_scaled(kernel: Kernel, acc: &mut [i32], d: i32, s: &[i32]) {
    #[cfg(target_arch = "x86_64")]
    if kernel == Kernel::Avx2 && crate::cpu::avx2() {
        return x86::add_scaled_avx2(acc, d, s);
    }
    let _ = kernel;
    add_scaled_portable(acc, d, s);
}

#[inline(always)]
fn add_scaled_portable(acc: &mut [i32], d: i32, s: &[i32]) {
    for (v, &x) in acc.iter_mut().zip(s) {
        *v += d * x;
    }
}

/// Rows gathered before one pass of a kernel over the accumulators.
pub(crate) const CHUNK: usize = 64;

/// `acc[o] += Σ_k d[k] · (weights[rows[k] · stride + o] as i8)` for every `o < acc.len()`.
///
/// `rows` and `d` have the same length (at most [`CHUNK`]); every row must lie inside
/// `weights` (`(row + 1) · stride ≤ weights.len()`) and `acc.len() ≤ stride`, else the
/// portable loop runs, which reads an out-of-range row as zeros. `|d| ≤ 255`, so each product
/// fits in `i16`.
pub(crate) fn add_rows(
    kernel: Kernel,
    acc: &mut [i32],
    weights: &[u8],
    stride: usize,
    rows: &[u32],
    d: &[i16],
) {
    let n = rows.len().min(d.len());
    let (rows, d) = (&rows[..n], &d[..n]);
    let inside = || {
        acc.len() <= stride
            && rows
                .iter()
                .all(|&r| (r as usize + 1) * stride <= weights.len())
    };
    #[cfg(target_arch = "aarch64")]
    if kernel == Kernel::Neon && inside() {
        return arm::add_rows_neon(acc, weights, stride, rows, d);
    }
    #[cfg(target_arch = "x86_64")]
    {
        let inside = inside();
        match kernel {
            Kernel::Sse2 if inside => return x86::add_rows_sse2(acc, weights, stride, rows, d),
            Kernel::Avx2 if inside && crate::cpu::avx2() => {
                return x86::add_rows_avx2(acc, weights, stride, rows, d);
            }
            _ => {}
        }
    }
    let _ = kernel;
    add_rows_portable(acc, weights, stride, rows, d)
}

fn add_rows_portable(acc: &mut [i32], weights: &[u8], stride: usize, rows: &[u32], d: &[i16]) {
    for (&r, &dk) in rows.iter().zip(d) {
        let start = (r as usize * stride).min(weights.len());
        let row = &weights[start..(start + acc.len()).min(weights.len())];
        for (v, &w) in acc.iter_mut().zip(row) {
            *v += (dk * (w as i8) as i16) as i32;
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
mod x86 {
    //! `unsafe` for `core::arch` intrinsics, measured in `tests/benches/nn.rs` (the int8 MLP's
    //! hidden layers went from the portable loop's per-row load and store of every accumulator
    //! to accumulators held in registers). Every pointer read is inside `weights`: the caller
    //! checked that each row `r` has `(r + 1) · stride ≤ weights.len()`, and blocks start at
    //! `o + width ≤ acc.len() ≤ stride`.

    use core::arch::x86_64::*;

    pub(super) fn add_scaled_avx2(acc: &mut [i32], d: i32, s: &[i32]) {
        // SAFETY: `add_scaled` calls this only where `crate::cpu::avx2()` found AVX2.
        unsafe { add_scaled_with_avx2(acc, d, s) }
    }

    #[target_feature(enable = "avx2")]
    fn add_scaled_with_avx2(acc: &mut [i32], d: i32, s: &[i32]) {
        super::add_scaled_portable(acc, d, s);
    }

    /// Requantises the leading blocks of 8 of `acc` that AVX2 can do exactly; returns how many
    /// values it did. `acc.len() · 4` bytes of `multipliers` and `shifts` exist.
    pub(super) fn requantize_avx2(
        acc: &mut [i32],
        multipliers: &[u8],
        shifts: &[u8],
        zero_point: i32,
    ) -> usize {
        // SAFETY: `requantize_all` calls this only where `crate::cpu::avx2()` found AVX2.
        unsafe { requantize_avx2_inner(acc, multipliers, shifts, zero_point) }
    }

    /// gemmlowp's rounding, 8 lanes at a time. With a right shift only, the saturating
    /// rounding doubling high multiply `(a·b + nudge) / 2^31` (truncating, nudge `2^30` or
    /// `1 - 2^30` by the product's sign) equals `(a·b + 2^30) >> 31` (flooring) for every pair
    /// but `i32::MIN · i32::MIN`, which is excluded; its low 32 bits come from a logical
    /// 64-bit shift. The rounding right shift is `(x >> e) + (x & mask > (mask >> 1) + (x < 0))`.
    #[target_feature(enable = "avx2")]
    fn requantize_avx2_inner(
        acc: &mut [i32],
        multipliers: &[u8],
        shifts: &[u8],
        zero_point: i32,
    ) -> usize {
        let blocks = acc.len() / 8;
        let mut done = 0;
        // SAFETY: every load and store covers `o..o + 8` with `o + 8 ≤ acc.len()`, and the
        // caller guarantees `4 · acc.len()` bytes of multipliers and shifts.
        unsafe {
            let zero = _mm256_setzero_si256();
            let one = _mm256_set1_epi32(1);
            let nudge = _mm256_set1_epi64x(1 << 30);
            let limit = _mm256_set1_epi32(1 << 30);
            let (lo, hi) = (_mm256_set1_epi32(-128), _mm256_set1_epi32(127));
            let zp = _mm256_set1_epi32(zero_point);
            for b in 0..blocks {
                let o = b * 8;
                let m = _mm256_loadu_si256(multipliers.as_ptr().add(4 * o) as *const __m256i);
                let s = _mm256_loadu_si256(shifts.as_ptr().add(4 * o) as *const __m256i);
                // A left shift, a right shift past 31, or `i32::MIN`: one at a time.
                let left = _mm256_or_si256(
                    _mm256_cmpgt_epi32(s, zero),
                    _mm256_cmpgt_epi32(_mm256_set1_epi32(-31), s),
                );
                let min = _mm256_cmpeq_epi32(m, _mm256_set1_epi32(i32::MIN));
                if _mm256_movemask_epi8(_mm256_or_si256(left, min)) != 0 {
                    break;
                }
                let p = acc.as_mut_ptr().add(o) as *mut __m256i;
                let x = _mm256_loadu_si256(p);
                let even = _mm256_add_epi64(_mm256_mul_epi32(x, m), nudge);
                let odd = _mm256_add_epi64(
                    _mm256_mul_epi32(_mm256_srli_epi64(x, 32), _mm256_srli_epi64(m, 32)),
                    nudge,
                );
                let high = _mm256_blend_epi32(
                    _mm256_srli_epi64(even, 31),
                    _mm256_slli_epi64(_mm256_srli_epi64(odd, 31), 32),
                    0b1010_1010,
                );
                let e = _mm256_sub_epi32(zero, s);
                let mask = _mm256_sub_epi32(_mm256_sllv_epi32(one, e), one);
                let remainder = _mm256_and_si256(high, mask);
                let negative = _mm256_cmpgt_epi32(zero, high);
                let threshold = _mm256_sub_epi32(_mm256_srai_epi32(mask, 1), negative);
                let up = _mm256_cmpgt_epi32(remainder, threshold);
                let shifted = _mm256_sub_epi32(_mm256_srav_epi32(high, e), up);
                // |zero point| < 2^24: clamping first keeps the sum from wrapping and gives the
                // same int8 as the saturating sum.
                let bounded = _mm256_max_epi32(_mm256_min_epi32(shifted, limit), zero_sub(limit));
                let q = _mm256_add_epi32(bounded, zp);
                _mm256_storeu_si256(p, _mm256_max_epi32(_mm256_min_epi32(q, hi), lo));
                done = o + 8;
            }
        }
        done
    }

    #[inline(always)]
    fn zero_sub(v: __m256i) -> __m256i {
        // SAFETY: only called from AVX2 code.
        unsafe { _mm256_sub_epi32(_mm256_setzero_si256(), v) }
    }

    /// Rows `k` and `k + 1` and their factors `(d0, d1)` as the two `i16` halves of an `i32`
    /// lane; past the last row, row `k` again with factor 0.
    #[inline(always)]
    fn row_pair(rows: &[u32], d: &[i16], k: usize) -> (usize, usize, i32) {
        let r0 = rows[k] as usize;
        let (r1, d1) = match rows.get(k + 1) {
            Some(&r) => (r as usize, d[k + 1]),
            None => (r0, 0),
        };
        (
            r0,
            r1,
            ((d1 as u16 as u32) << 16 | d[k] as u16 as u32) as i32,
        )
    }

    pub(super) fn add_rows_sse2(
        acc: &mut [i32],
        weights: &[u8],
        stride: usize,
        rows: &[u32],
        d: &[i16],
    ) {
        let blocks = acc.len() / 16;
        let base = weights.as_ptr();
        for b in 0..blocks {
            let o = b * 16;
            // SAFETY: SSE2 is part of every x86-64; the reads are inside `weights` (module
            // comment) and the accumulator block `o..o + 16` inside `acc`.
            unsafe {
                let a = acc.as_mut_ptr().add(o) as *mut __m128i;
                let mut s = [
                    _mm_loadu_si128(a),
                    _mm_loadu_si128(a.add(1)),
                    _mm_loadu_si128(a.add(2)),
                    _mm_loadu_si128(a.add(3)),
                ];
                let mut k = 0;
                while k < rows.len() {
                    let (r0, r1, both) = row_pair(rows, d, k);
                    let p = _mm_set1_epi32(both);
                    let x = _mm_loadu_si128(base.add(r0 * stride + o) as *const __m128i);
                    let y = _mm_loadu_si128(base.add(r1 * stride + o) as *const __m128i);
                    // Bytes x0 y0 x1 y1 ...; doubled and shifted right, words x0 y0 x1 y1 ...
                    // sign-extended: each i32 lane of the multiply-add is x_j·d0 + y_j·d1.
                    let lo = _mm_unpacklo_epi8(x, y);
                    let hi = _mm_unpackhi_epi8(x, y);
                    let w = [
                        _mm_srai_epi16(_mm_unpacklo_epi8(lo, lo), 8),
                        _mm_srai_epi16(_mm_unpackhi_epi8(lo, lo), 8),
                        _mm_srai_epi16(_mm_unpacklo_epi8(hi, hi), 8),
                        _mm_srai_epi16(_mm_unpackhi_epi8(hi, hi), 8),
                    ];
                    for (sj, wj) in s.iter_mut().zip(w) {
                        *sj = _mm_add_epi32(*sj, _mm_madd_epi16(wj, p));
                    }
                    k += 2;
                }
                for (j, sj) in s.into_iter().enumerate() {
                    _mm_storeu_si128(a.add(j), sj);
                }
            }
        }
        let mut done = blocks * 16;
        if acc.len() - done >= 8 {
            let o = done;
            // SAFETY: as above, for the block `o..o + 8` (8 bytes of each row).
            unsafe {
                let a = acc.as_mut_ptr().add(o) as *mut __m128i;
                let mut s = [_mm_loadu_si128(a), _mm_loadu_si128(a.add(1))];
                for k in (0..rows.len()).step_by(2) {
                    let (r0, r1, both) = row_pair(rows, d, k);
                    let p = _mm_set1_epi32(both);
                    let x = _mm_loadl_epi64(base.add(r0 * stride + o) as *const __m128i);
                    let y = _mm_loadl_epi64(base.add(r1 * stride + o) as *const __m128i);
                    let lo = _mm_unpacklo_epi8(x, y);
                    let w = [
                        _mm_srai_epi16(_mm_unpacklo_epi8(lo, lo), 8),
                        _mm_srai_epi16(_mm_unpackhi_epi8(lo, lo), 8),
                    ];
                    for (sj, wj) in s.iter_mut().zip(w) {
                        *sj = _mm_add_epi32(*sj, _mm_madd_epi16(wj, p));
                    }
                }
                _mm_storeu_si128(a, s[0]);
                _mm_storeu_si128(a.add(1), s[1]);
            }
            done += 8;
        }
        super::add_rows_portable(&mut acc[done..], &weights[done..], stride, rows, d);
    }

    pub(super) fn add_rows_avx2(
        acc: &mut [i32],
        weights: &[u8],
        stride: usize,
        rows: &[u32],
        d: &[i16],
    ) {
        // SAFETY: `add_rows` calls this only where `crate::cpu::avx2()` found AVX2.
        unsafe { avx2(acc, weights, stride, rows, d) }
    }

    #[target_feature(enable = "avx2")]
    fn avx2(acc: &mut [i32], weights: &[u8], stride: usize, rows: &[u32], d: &[i16]) {
        let blocks = acc.len() / 32;
        let base = weights.as_ptr();
        for b in 0..blocks {
            let o = b * 32;
            // SAFETY: as in `add_rows_sse2`, with blocks of 32.
            unsafe {
                let a = acc.as_mut_ptr().add(o) as *mut __m256i;
                // Lanes of the multiply-adds below: s[0] holds outputs 0-3 | 8-11, s[1] 4-7 |
                // 12-15, s[2] 16-19 | 24-27, s[3] 20-23 | 28-31 (unpacking works per 128 bits).
                let mut s = [_mm256_setzero_si256(); 4];
                let mut k = 0;
                while k < rows.len() {
                    let (r0, r1, both) = row_pair(rows, d, k);
                    let p = _mm256_set1_epi32(both);
                    let x = base.add(r0 * stride + o) as *const __m128i;
                    let y = base.add(r1 * stride + o) as *const __m128i;
                    for h in 0..2 {
                        let xs = _mm256_cvtepi8_epi16(_mm_loadu_si128(x.add(h)));
                        let ys = _mm256_cvtepi8_epi16(_mm_loadu_si128(y.add(h)));
                        let lo = _mm256_unpacklo_epi16(xs, ys);
                        let hi = _mm256_unpackhi_epi16(xs, ys);
                        s[2 * h] = _mm256_add_epi32(s[2 * h], _mm256_madd_epi16(lo, p));
                        s[2 * h + 1] = _mm256_add_epi32(s[2 * h + 1], _mm256_madd_epi16(hi, p));
                    }
                    k += 2;
                }
                for h in 0..2 {
                    let (lo, hi) = (s[2 * h], s[2 * h + 1]);
                    let first = _mm256_permute2x128_si256(lo, hi, 0x20);
                    let second = _mm256_permute2x128_si256(lo, hi, 0x31);
                    let p0 = a.add(2 * h);
                    let p1 = a.add(2 * h + 1);
                    _mm256_storeu_si256(p0, _mm256_add_epi32(_mm256_loadu_si256(p0), first));
                    _mm256_storeu_si256(p1, _mm256_add_epi32(_mm256_loadu_si256(p1), second));
                }
            }
        }
        let done = blocks * 32;
        add_rows_sse2(&mut acc[done..], &weights[done..], stride, rows, d);
    }
}

#[cfg(target_arch = "aarch64")]
#[allow(unsafe_code)]
mod arm {
    //! `unsafe` for `core::arch` loads and stores: every read is inside `weights` (the caller
    //! checked `(r + 1) · stride ≤ weights.len()` for each row, and blocks end at
    //! `o + width ≤ acc.len() ≤ stride`) and every accumulator block inside `acc`. NEON is part
    //! of every aarch64 target, so no detection is needed. Checked under `qemu-aarch64` in CI
    //! against the portable loop; its speed was not measured (no Arm machine here).

    use core::arch::aarch64::*;

    pub(super) fn add_rows_neon(
        acc: &mut [i32],
        weights: &[u8],
        stride: usize,
        rows: &[u32],
        d: &[i16],
    ) {
        let base = weights.as_ptr() as *const i8;
        let blocks = acc.len() / 16;
        for b in 0..blocks {
            let o = b * 16;
            // SAFETY: the block `o..o + 16` of `acc` and of each row (module comment).
            unsafe {
                let a = acc.as_mut_ptr().add(o);
                let mut s = [
                    vld1q_s32(a),
                    vld1q_s32(a.add(4)),
                    vld1q_s32(a.add(8)),
                    vld1q_s32(a.add(12)),
                ];
                for (&r, &dk) in rows.iter().zip(d) {
                    let w = vld1q_s8(base.add(r as usize * stride + o));
                    let (lo, hi) = (vmovl_s8(vget_low_s8(w)), vmovl_high_s8(w));
                    s[0] = vmlal_n_s16(s[0], vget_low_s16(lo), dk);
                    s[1] = vmlal_high_n_s16(s[1], lo, dk);
                    s[2] = vmlal_n_s16(s[2], vget_low_s16(hi), dk);
                    s[3] = vmlal_high_n_s16(s[3], hi, dk);
                }
                for (j, sj) in s.into_iter().enumerate() {
                    vst1q_s32(a.add(4 * j), sj);
                }
            }
        }
        let mut done = blocks * 16;
        if acc.len() - done >= 8 {
            let o = done;
            // SAFETY: as above, for the block `o..o + 8`.
            unsafe {
                let a = acc.as_mut_ptr().add(o);
                let mut s = [vld1q_s32(a), vld1q_s32(a.add(4))];
                for (&r, &dk) in rows.iter().zip(d) {
                    let w = vmovl_s8(vld1_s8(base.add(r as usize * stride + o)));
                    s[0] = vmlal_n_s16(s[0], vget_low_s16(w), dk);
                    s[1] = vmlal_high_n_s16(s[1], w, dk);
                }
                vst1q_s32(a, s[0]);
                vst1q_s32(a.add(4), s[1]);
            }
            done += 8;
        }
        super::add_rows_portable(&mut acc[done..], &weights[done..], stride, rows, d);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::quant::requantize;

    /// `Kernel::best` picks AVX2 exactly where std's own detection finds it.
    #[test]
    #[cfg(target_arch = "x86_64")]
    fn best_is_avx2_where_the_cpu_has_it() {
        let best = if std::is_x86_feature_detected!("avx2") {
            Kernel::Avx2
        } else {
            Kernel::Sse2
        };
        assert_eq!(Kernel::best(), best);
    }

    /// A xorshift64 stream from `seed` (not 0).
    fn xorshift(mut s: u64) -> impl FnMut() -> u64 {
        move || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            s
        }
    }

    /// Every kernel sums exactly what the portable loop sums, on layers of every width from 1
    /// to 100 outputs (full blocks, the ends of layers, narrow layers) and on row sets that
    /// include the matrix's last rows, whose reads past the layer's end must stay inside it.
    #[test]
    fn add_rows_equals_the_portable_loop_on_every_kernel_and_width() {
        let mut next = xorshift(0x2545_F491_4F6C_DD1Du64);
        let mut weights = [0u8; 100 * 40];
        for w in weights.iter_mut() {
            *w = next() as u8;
        }
        for stride in 1..=100usize {
            let nrows = (weights.len() / stride).min(40);
            let weights = &weights[..nrows * stride];
            for round in 0..6 {
                let n = (next() % (CHUNK as u64 + 1)) as usize;
                let mut rows = [0u32; CHUNK];
                let mut d = [0i16; CHUNK];
                for k in 0..n {
                    // Every other round ends on the matrix's last rows.
                    rows[k] = match round % 2 {
                        0 => (next() % nrows as u64) as u32,
                        _ => (nrows - 1 - k.min(nrows - 1) % 3) as u32,
                    };
                    d[k] = (next() % 511) as i16 - 255;
                }
                let start: [i32; 100] = core::array::from_fn(|_| (next() % 2001) as i32 - 1000);
                let mut want = start;
                add_rows_portable(&mut want[..stride], weights, stride, &rows[..n], &d[..n]);
                for kernel in Kernel::available().into_iter().flatten() {
                    let mut got = start;
                    add_rows(
                        kernel,
                        &mut got[..stride],
                        weights,
                        stride,
                        &rows[..n],
                        &d[..n],
                    );
                    assert_eq!(got, want, "{} stride {stride} round {round}", kernel.name());
                }
            }
        }
    }

    /// Every kernel requantises exactly as the scalar reference, on random accumulators,
    /// multipliers and shifts and on the rounding ties of every shift, with blocks that the
    /// fast path must hand back to the scalar one (a left shift, `i32::MIN`, a shift past 31).
    #[test]
    fn requantize_all_equals_the_scalar_reference_on_every_kernel() {
        let mut next = xorshift(0x9E37_79B9_7F4A_7C15u64);
        for round in 0..400 {
            let n = 1 + (next() % 40) as usize;
            let mut acc = [0i32; 40];
            let (mut m, mut sh) = ([0u8; 160], [0u8; 160]);
            for o in 0..n {
                let shift = -((next() % 32) as i32);
                let mult = match next() % 8 {
                    0 => next() as i32,
                    _ => (1 << 30) + (next() % (1 << 30)) as i32,
                };
                let x = match next() % 4 {
                    // A tie of the rounding shift: `k · 2^e + 2^(e-1)` after the multiply by
                    // 2^31 (M = 2^30 halves, so pick x to land on the tie), either sign.
                    0 => {
                        let e = (-shift) as u32;
                        let k = (next() % 1000) as i32 - 500;
                        (k << e.min(20)).wrapping_add(1 << e.saturating_sub(1).min(20))
                    }
                    1 => next() as i32,
                    _ => (next() % 200_000) as i32 - 100_000,
                };
                let (mult, shift) = match round % 50 {
                    1 if o == 3 => (mult, 2),
                    2 if o == 5 => (i32::MIN, shift),
                    3 if o == 1 => (mult, -40),
                    _ => (mult, shift),
                };
                acc[o] = x;
                m[4 * o..4 * o + 4].copy_from_slice(&mult.to_le_bytes());
                sh[4 * o..4 * o + 4].copy_from_slice(&shift.to_le_bytes());
            }
            let zp = (next() % 256) as i32 - 128;
            let want: heapless::Vec<i32, 40> = (0..n)
                .map(|o| {
                    let (mu, shift) = (read_i32(&m, o), read_i32(&sh, o));
                    requantize(acc[o], mu, shift, zp) as i32
                })
                .collect();
            for kernel in Kernel::available().into_iter().flatten() {
                let mut got = acc;
                requantize_all(kernel, &mut got[..n], &m[..4 * n], &sh[..4 * n], zp);
                assert_eq!(&got[..n], &want[..], "{} round {round}", kernel.name());
            }
        }
    }
}
