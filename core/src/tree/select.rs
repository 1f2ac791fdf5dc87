//! Choosing the colour to follow when a [`TreeSet`](super::TreeSet) holds several.

/// Which colour the pipeline follows.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Follow {
    /// Always the colour at this index of the set.
    Index(usize),
    /// The colour with the most line pixels in the frame. A different colour takes over only
    /// after it has led for `switch_after` consecutive frames (at least 1), so that a patch of a
    /// similar hue does not make the robot flicker between lines.
    Auto {
        /// Consecutive frames a new leader must lead before it is followed.
        switch_after: u16,
    },
}

/// Applies a [`Follow`] policy frame after frame.
#[derive(Clone, Debug)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct ColorSelector {
    follow: Follow,
    current: Option<usize>,
    challenger: usize,
    streak: u16,
}

impl ColorSelector {
    /// A selector that has seen no frame yet.
    pub const fn new(follow: Follow) -> ColorSelector {
        ColorSelector {
            follow,
            current: None,
            challenger: 0,
            streak: 0,
        }
    }

    /// The colour followed now (`None` in auto mode before the first frame).
    pub fn current(&self) -> Option<usize> {
        match self.follow {
            Follow::Index(i) => Some(i),
            Follow::Auto { .. } => self.current,
        }
    }

    /// Picks the colour for this frame from each colour's line-pixel count. In auto mode the first
    /// frame takes the leader at once; ties keep the current colour, else the lowest index wins.
    pub fn select(&mut self, line_pixels: &[u32]) -> usize {
        let switch_after = match self.follow {
            Follow::Index(i) => return i,
            Follow::Auto { switch_after } => switch_after.max(1),
        };
        let mut leader = 0;
        for (i, &n) in line_pixels.iter().enumerate() {
            if n > line_pixels[leader] {
                leader = i;
            }
        }
        let current = match self.current {
            None => {
                self.current = Some(leader);
                return leader;
            }
            Some(c) => c,
        };
        let current_count = line_pixels.get(current).copied().unwrap_or(0);
        if leader == current || line_pixels.get(leader).copied().unwrap_or(0) <= current_count {
            self.streak = 0;
            return current;
        }
        if leader == self.challenger && self.streak > 0 {
            self.streak = self.streak.saturating_add(1);
        } else {
            self.challenger = leader;
            self.streak = 1;
        }
        if self.streak >= switch_after {
            self.current = Some(leader);
            self.streak = 0;
            return leader;
        }
        current
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn auto_switches_only_after_a_steady_lead() {
        let mut s = ColorSelector::new(Follow::Auto { switch_after: 3 });
        assert_eq!(s.select(&[10, 50]), 1); // first frame: the leader at once
        assert_eq!(s.select(&[60, 50]), 1);
        assert_eq!(s.select(&[60, 50]), 1);
        assert_eq!(s.select(&[40, 50]), 1); // the lead broke: streak restarts
        assert_eq!(s.select(&[60, 50]), 1);
        assert_eq!(s.select(&[60, 50]), 1);
        assert_eq!(s.select(&[60, 50]), 0); // third consecutive frame
        assert_eq!(s.select(&[50, 50]), 0); // a tie keeps the current colour
    }

    #[test]
    fn fixed_index_ignores_counts() {
        let mut s = ColorSelector::new(Follow::Index(2));
        assert_eq!(s.select(&[100, 100, 0]), 2);
        assert_eq!(s.current(), Some(2));
    }
}
