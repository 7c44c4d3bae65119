//! The one description of where an operand's rows lie in a buffer of f32 ([`RowLayout`]),
//! used by every kernel that reads or writes rows at a stride: the model's attention and row
//! copies, the history window's parts and the decoder's output (`scratch`), and the planner's
//! patch cuts and window slide.

/// Rows in a buffer of f32, in groups (a candidate's tokens, a batch's history slots): row `i`
/// of group `g` starts at value `(g·group + first + i)·stride + offset`. With the default
/// `group = 1, first = 0`, row `r` starts at `offset + r·stride`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RowLayout {
    /// Distance between the starts of consecutive rows.
    pub stride: usize,
    /// Where row 0 starts (a column when several operands share a row).
    pub offset: usize,
    /// Rows between the starts of consecutive groups (0: every group reads group 0's rows).
    pub group: usize,
    /// Row of position 0 within a group.
    pub first: usize,
}

impl RowLayout {
    /// Rows `stride` apart, row 0 at `offset`.
    pub const fn new(stride: usize, offset: usize) -> RowLayout {
        RowLayout {
            stride,
            offset,
            group: 1,
            first: 0,
        }
    }

    /// Rows of `width` values one after the other from the start of the buffer.
    pub const fn packed(width: usize) -> RowLayout {
        RowLayout::new(width, 0)
    }

    /// Rows `stride` apart from `offset`, `group` rows per group (candidate).
    pub const fn grouped(stride: usize, offset: usize, group: usize) -> RowLayout {
        RowLayout {
            group,
            ..RowLayout::new(stride, offset)
        }
    }

    /// Slot `t` of a `[B, slots, row]` buffer (each of `B` candidates holds `slots` rows of
    /// `row` values): row `b` is candidate `b`'s row `t` (tests; the planner cuts several
    /// slots at once through [`RowLayout::grouped`] rows).
    #[cfg(test)]
    pub const fn slot(t: usize, slots: usize, row: usize) -> RowLayout {
        RowLayout::new(slots * row, t * row)
    }

    /// Where row `i` of group `g` starts (saturating, so absurd layouts fail the size checks
    /// instead of overflowing).
    pub fn start(&self, g: usize, i: usize) -> usize {
        g.saturating_mul(self.group)
            .saturating_add(self.first)
            .saturating_add(i)
            .saturating_mul(self.stride)
            .saturating_add(self.offset)
    }

    /// One past the last value of row `i` of group `g`, `width` values wide: the values a
    /// buffer needs to hold those rows (saturating).
    pub fn end(&self, (g, i): (usize, usize), width: usize) -> usize {
        self.start(g, i).saturating_add(width)
    }

    /// Where the groups start: group `g`'s row 0 at `offset + g·stride` of the result.
    pub fn groups(&self) -> RowLayout {
        RowLayout::new(self.group.saturating_mul(self.stride), self.start(0, 0))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_start_at_their_group_and_position() {
        let r = RowLayout {
            stride: 10,
            offset: 3,
            group: 4,
            first: 1,
        };
        assert_eq!(r.start(2, 1), (2 * 4 + 1 + 1) * 10 + 3);
        assert_eq!(r.end((0, 0), 5), 10 + 3 + 5);
        assert_eq!(r.groups(), RowLayout::new(40, 13));
        assert_eq!(RowLayout::slot(2, 5, 8).start(3, 0), (3 * 5 + 2) * 8);
        assert_eq!(RowLayout::grouped(6, 0, 0).start(7, 2), 12);
        assert_eq!(RowLayout::packed(6).end((usize::MAX, 0), 6), usize::MAX);
    }
}
