//! A fixed-capacity delay line: the plant's study options `torque_delay_cycles` (the torque
//! applied is the one given `d` steps earlier) and `sensor_delay_cycles` (the force reading
//! published is `d` readings old). They let a lockstep run reproduce a loop with whole
//! cycles of delay exactly and deterministically, to check the stability analysis against.

/// Longest delay the plant offers, in cycles. A loop at 1 kHz with 16 ms of delay is far
/// beyond any sane interaction controller; the analysis accepts up to twice this.
pub const MAX_DELAY_CYCLES: u32 = 16;

/// A delay of `d` pushes, in a fixed ring (no allocation, constant time per push).
///
/// Before `d` values have been pushed, the first value pushed comes out: the ring starts
/// full of it. So a delayed torque is never one nobody sent (zero torque would drop the arm),
/// and a delayed reading is never a force that was not measured. With `d = 0` a push returns
/// its argument unchanged, bit for bit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DelayLine<T: Copy> {
    buf: [T; MAX_DELAY_CYCLES as usize],
    delay: usize,
    head: usize,
    primed: bool,
}

impl<T: Copy> DelayLine<T> {
    /// A line of `delay` cycles (clamped to [`MAX_DELAY_CYCLES`]: validate the configuration
    /// first); `fill` is only a placeholder until the first push.
    pub fn new(delay: u32, fill: T) -> Self {
        DelayLine {
            buf: [fill; MAX_DELAY_CYCLES as usize],
            delay: delay.min(MAX_DELAY_CYCLES) as usize,
            head: 0,
            primed: false,
        }
    }

    /// The delay in cycles.
    pub fn delay(&self) -> u32 {
        self.delay as u32
    }

    /// Pushes `value` and returns the value pushed `delay` calls earlier (the first value
    /// pushed, while fewer than `delay` came before it).
    pub fn push(&mut self, value: T) -> T {
        if self.delay == 0 {
            return value;
        }
        if !self.primed {
            self.buf[..self.delay].fill(value);
            self.primed = true;
        }
        let out = self.buf[self.head];
        self.buf[self.head] = value;
        self.head = (self.head + 1) % self.delay;
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zero_delay_passes_values_through() {
        let mut d = DelayLine::new(0, 0.0);
        for x in [1.5, -2.0, f64::MIN_POSITIVE, 3.0] {
            assert_eq!(d.push(x).to_bits(), x.to_bits());
        }
    }

    #[test]
    fn delay_returns_the_value_pushed_d_calls_earlier_and_starts_with_the_first() {
        for delay in [1u32, 2, 5, MAX_DELAY_CYCLES] {
            let mut d = DelayLine::new(delay, -1.0);
            let out: Vec<f64> = (0..40).map(|i| d.push(10.0 + i as f64)).collect();
            for (i, &y) in out.iter().enumerate() {
                let want = if i < delay as usize {
                    10.0
                } else {
                    10.0 + (i - delay as usize) as f64
                };
                assert_eq!(y, want, "delay {delay}, push {i}");
            }
        }
    }

    #[test]
    fn delay_is_clamped_to_the_capacity() {
        let d = DelayLine::new(1000, 0u8);
        assert_eq!(d.delay(), MAX_DELAY_CYCLES);
    }
}
