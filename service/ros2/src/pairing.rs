//! Left and right images waiting for their pair, and the pairing.

use graft_bag::convert;
use graft_bag::msg::Header;
use std::collections::VecDeque;

/// One camera's images waiting for their pair: (stamp, header, image), oldest first.
pub(crate) type Waiting = VecDeque<(u64, Header, convert::CameraImage)>;

/// The newest left image with a right one within `slop_ns`; both queues lose it and
/// everything older.
pub(crate) fn pair(
    left: &mut Waiting,
    right: &mut Waiting,
    slop_ns: u64,
) -> Option<(Header, convert::CameraImage, convert::CameraImage)> {
    let (li, ri) = left.iter().enumerate().rev().find_map(|(li, (stamp, _, _))| {
        right.iter().position(|(r, _, _)| r.abs_diff(*stamp) <= slop_ns).map(|ri| (li, ri))
    })?;
    let (_, header, l) = left.drain(..=li).next_back()?;
    let (_, _, r) = right.drain(..=ri).next_back()?;
    Some((header, l, r))
}

pub(crate) fn stamp_ns(h: &Header) -> u64 {
    h.stamp.as_ns()
}

#[cfg(test)]
mod tests {
    use super::*;
    use graft_bag::convert;
    use graft_client::schemas::PixelEncoding;

    #[test]
    fn the_newest_pair_within_the_slop_wins_and_older_images_go() {
        let image = |stamp: u64| {
            let h = convert::header(stamp, "camera_left");
            let img = convert::CameraImage {
                encoding: PixelEncoding::Mono8,
                width: 1,
                height: 1,
                pixels: vec![stamp as u8],
            };
            (stamp, h, img)
        };
        let mut left: Waiting = [10, 20, 30].map(image).into();
        let mut right: Waiting = [11, 20, 29].map(image).into();
        // Exact stamps: 20 (30 has no right image at 30).
        let (h, l, r) = pair(&mut left, &mut right, 0).unwrap();
        assert_eq!((stamp_ns(&h), l.pixels[0], r.pixels[0]), (20, 20, 20));
        assert_eq!((left.len(), right.len()), (1, 1), "10 and 11 are dropped with their pair's predecessors");
        // 1 ns of slop pairs 30 with 29.
        assert!(pair(&mut left, &mut right, 0).is_none());
        let (h, _, r) = pair(&mut left, &mut right, 1).unwrap();
        assert_eq!((stamp_ns(&h), r.pixels[0]), (30, 29));
    }
}
