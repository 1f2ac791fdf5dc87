//! int8 arithmetic of the TFLite scheme.
//!
//! Activations are asymmetric int8 per tensor (`real = scale * (q - zero_point)`), weights are
//! symmetric int8 per output channel (zero point 0), biases int32 with scale
//! `input_scale * weight_scale[o]`. An int32 accumulator is brought back to int8 by a
//! fixed-point multiplier `M` (Q31, in `[2^30, 2^31)`) and a power-of-two `shift`, computed on
//! the host from the real multiplier `input_scale * weight_scale[o] / output_scale`.
//!
//! **Rounding**: TFLite's reference / TFLM *double rounding*, exactly gemmlowp's definitions —
//! a saturating rounding doubling high multiply (ties towards +inf), then a rounding right shift
//! (ties away from zero). The result is within 1 of `round(acc * real_multiplier)`; the tests
//! check both that bound and exact values.

/// `(a * b * 2) >> 32` with rounding (ties towards +inf), saturating the single overflow case (gemmlowp's
/// `SaturatingRoundingDoublingHighMul`).
#[inline(always)]
pub fn saturating_rounding_doubling_high_mul(a: i32, b: i32) -> i32 {
    if a == i32::MIN && b == i32::MIN {
        return i32::MAX;
    }
    let ab = a as i64 * b as i64;
    let nudge: i64 = if ab >= 0 { 1 << 30 } else { 1 - (1 << 30) };
    ((ab + nudge) / (1i64 << 31)) as i32
}

/// `x / 2^exponent` rounded half away from zero (gemmlowp's `RoundingDivideByPOT`),
/// for `exponent` in 0..=31.
#[inline(always)]
pub fn rounding_divide_by_pot(x: i32, exponent: u32) -> i32 {
    let exponent = exponent.min(31);
    let mask = ((1i64 << exponent) - 1) as i32;
    let remainder = x & mask;
    let threshold = (mask >> 1) + (x < 0) as i32;
    (x >> exponent) + (remainder > threshold) as i32
}

/// TFLite's `MultiplyByQuantizedMultiplier`: `x * M * 2^shift / 2^31`, double rounding.
#[inline(always)]
pub fn multiply_by_quantized_multiplier(x: i32, multiplier: i32, shift: i32) -> i32 {
    let left = shift.clamp(0, 31) as u32;
    let right = (-shift).clamp(0, 31) as u32;
    rounding_divide_by_pot(
        saturating_rounding_doubling_high_mul(x.saturating_mul(1 << left), multiplier),
        right,
    )
}

/// Requantises an accumulator to int8 around `zero_point`.
#[inline(always)]
pub fn requantize(acc: i32, multiplier: i32, shift: i32, zero_point: i32) -> i8 {
    (multiply_by_quantized_multiplier(acc, multiplier, shift).saturating_add(zero_point))
        .clamp(-128, 127) as i8
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gemmlowp_reference_values() {
        // 0.5 in Q31 halves; ties round away from zero at both steps.
        let half = 1 << 30;
        assert_eq!(multiply_by_quantized_multiplier(7, half, 0), 4); // 3.5 -> 4
        // gemmlowp's high multiply rounds ties towards +inf: -3.5 -> -3.
        assert_eq!(multiply_by_quantized_multiplier(-7, half, 0), -3);
        assert_eq!(multiply_by_quantized_multiplier(100, half, -2), 13); // 12.5 -> 13
        assert_eq!(multiply_by_quantized_multiplier(-100, half, -2), -13);
        assert_eq!(rounding_divide_by_pot(5, 1), 3);
        assert_eq!(rounding_divide_by_pot(-5, 1), -3);
        assert_eq!(rounding_divide_by_pot(4, 1), 2);
        assert_eq!(
            saturating_rounding_doubling_high_mul(i32::MIN, i32::MIN),
            i32::MAX
        );
        assert_eq!(requantize(1000, half, 0, 10), 127);
        assert_eq!(requantize(-1000, half, 0, 10), -128);
    }

    #[test]
    fn within_one_of_exact_rounding() {
        // Multipliers in [2^30, 2^31) and shifts as the host computes them.
        let mut s = 0x2545_F491_u64;
        for _ in 0..20_000 {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            let m = (1 << 30) + (s % (1 << 30)) as i32;
            let shift = -(((s >> 32) % 12) as i32);
            let x = ((s >> 40) as i32 % 2_000_000) - 1_000_000;
            let exact = x as f64 * m as f64 / (1u64 << 31) as f64 * 2f64.powi(shift);
            let got = multiply_by_quantized_multiplier(x, m, shift) as f64;
            assert!(
                (got - exact).abs() <= 1.0,
                "{x} {m} {shift}: {got} vs {exact}"
            );
        }
    }
}
