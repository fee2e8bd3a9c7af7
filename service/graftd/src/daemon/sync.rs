//! Frame sync: match left image, right image and LiDAR scan of one capture.
//!
//! Parts are matched by frame id, or by capture stamp within a tolerance. The newest complete
//! pair wins; every part that will never be processed is handed back with a [`DropReason`], so
//! the caller can count it: nothing is lost silently. Generic over the held part `T` (an
//! iceoryx2 sample in the daemon, a plain value in tests), holding at most
//! [`FrameSync::MAX_PENDING`] parts per stream so a flood cannot grow memory.

use std::collections::VecDeque;
use std::time::Duration;

/// How parts of one capture are recognised.
#[derive(Debug, Clone, Copy, PartialEq, serde::Deserialize, serde::Serialize)]
#[serde(rename_all = "kebab-case", tag = "mode")]
pub enum MatchBy {
    /// Same `frame_id` in every header.
    FrameId,
    /// Capture stamps within `tolerance_ms` of the left image's.
    Stamp { tolerance_ms: f64 },
}

/// The input streams ([`Stream::name`]: as in the stats line).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, strum::IntoStaticStr, strum::VariantArray)]
#[strum(serialize_all = "snake_case")]
pub enum Stream {
    Left,
    Right,
    Lidar,
}

impl Stream {
    pub const ALL: &'static [Stream] = <Self as strum::VariantArray>::VARIANTS;

    pub fn name(self) -> &'static str {
        self.into()
    }
}

/// Why a part was dropped without being processed ([`DropReason::name`]: as in the stats
/// line).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, strum::IntoStaticStr, strum::VariantArray)]
#[strum(serialize_all = "snake_case")]
pub enum DropReason {
    /// A newer complete set was processed first (newest frame wins).
    Superseded,
    /// Older than (or the same capture as) a set already processed: it arrived too late.
    Stale,
    /// More parts of this stream were waiting than the sync holds.
    Overflow,
    /// Waited longer than `sync.max_age_ms` (from its capture stamp) without a partner.
    Expired,
}

impl DropReason {
    pub const ALL: &'static [DropReason] = <Self as strum::VariantArray>::VARIANTS;

    pub fn name(self) -> &'static str {
        self.into()
    }
}

/// One part waiting for its partners.
#[derive(Debug)]
pub struct Part<T> {
    pub frame_id: u64,
    pub stamp_ns: u64,
    pub value: T,
}

/// A complete input set, ready for the engine.
#[derive(Debug)]
pub struct FrameSet<T> {
    pub left: Part<T>,
    pub right: Part<T>,
    /// `None` when no scan matched within the wait: the frame runs unguided, flagged.
    pub lidar: Option<Part<T>>,
    /// When the set became complete (or the LiDAR wait ran out), monotonic ns.
    pub complete_ns: u64,
}

/// What [`FrameSync::poll`] decided.
#[derive(Debug)]
pub enum Poll<T> {
    /// A set to process.
    Ready(FrameSet<T>),
    /// A pair is waiting for its LiDAR scan; poll again after at most this long.
    WaitingForLidar(Duration),
    /// Nothing complete.
    Idle,
}

/// Matches parts into frame sets.
#[derive(Debug)]
pub struct FrameSync<T> {
    match_by: MatchBy,
    lidar_wait_ns: u64,
    /// Parts whose capture stamp is older than this when polled are dropped as expired, so a
    /// part that never finds partners cannot block its stream.
    max_age_ns: u64,
    pending: [VecDeque<Part<T>>; 3],
    /// Key of the newest set handed out: anything at or before it is stale.
    last_processed: Option<(u64, u64)>,
    /// When the newest pair started waiting for its scan (monotonic ns), with its key.
    pair_since: Option<((u64, u64), u64)>,
}

impl<T> FrameSync<T> {
    /// Parts held per stream at most. Matches the iceoryx2 subscribers' borrow limit.
    pub const MAX_PENDING: usize = 2;

    /// `lidar_wait`: how long a complete image pair waits for its scan before running
    /// unguided; `max_age`: how old (since capture) a waiting part may get.
    pub fn new(match_by: MatchBy, lidar_wait: Duration, max_age: Duration) -> Self {
        Self {
            match_by,
            lidar_wait_ns: u64::try_from(lidar_wait.as_nanos()).unwrap_or(u64::MAX),
            max_age_ns: u64::try_from(max_age.as_nanos()).unwrap_or(u64::MAX),
            pending: Default::default(),
            last_processed: None,
            pair_since: None,
        }
    }

    /// Adds a part, handing any part this displaces (or the part itself, if stale) to
    /// `dropped`. Returns true when the part's frame id went backwards with a newer stamp: a
    /// restarted producer, accepted as the start of a new sequence (worth a log line).
    pub fn push(
        &mut self,
        stream: Stream,
        part: Part<T>,
        dropped: &mut impl FnMut(Stream, DropReason, Part<T>),
    ) -> bool {
        if self.is_stale(&part) {
            dropped(stream, DropReason::Stale, part);
            return false;
        }
        let restarted = matches!((self.match_by, self.last_processed), (MatchBy::FrameId, Some((id, _))) if part.frame_id < id);
        let queue = &mut self.pending[stream as usize];
        // One producer's captures are ordered in time: an older one than the newest waiting is stale.
        if queue.back().is_some_and(|newest| newest.stamp_ns > part.stamp_ns) {
            dropped(stream, DropReason::Stale, part);
            return false;
        }
        queue.push_back(part);
        while queue.len() > Self::MAX_PENDING {
            let oldest = queue.pop_front().expect("non-empty");
            dropped(stream, DropReason::Overflow, oldest);
        }
        restarted
    }

    /// At or before the capture processed last. In frame-id mode an id that went backwards with
    /// a newer stamp is not stale but a restarted sequence.
    fn is_stale(&self, part: &Part<T>) -> bool {
        let Some((last_id, last_stamp)) = self.last_processed else { return false };
        match self.match_by {
            MatchBy::FrameId => {
                part.frame_id == last_id || (part.frame_id < last_id && part.stamp_ns <= last_stamp)
            }
            MatchBy::Stamp { tolerance_ms } => {
                part.stamp_ns <= last_stamp.saturating_add((tolerance_ms * 1e6) as u64)
            }
        }
    }

    /// Takes the newest complete set, if any, handing every older part to `dropped`, and
    /// every part older than the maximum age first.
    pub fn poll(&mut self, now_ns: u64, dropped: &mut impl FnMut(Stream, DropReason, Part<T>)) -> Poll<T> {
        for &stream in Stream::ALL {
            let queue = &mut self.pending[stream as usize];
            while queue.front().is_some_and(|p| now_ns.saturating_sub(p.stamp_ns) > self.max_age_ns) {
                dropped(stream, DropReason::Expired, queue.pop_front().expect("non-empty"));
            }
        }
        let Some((li, ri)) = self.newest_pair() else { return Poll::Idle };
        let pair_key = self.key(&self.pending[Stream::Left as usize][li]);
        let lidar_index = self.matching_index(Stream::Lidar, li);
        let waited_since = match self.pair_since {
            Some((key, since)) if key == pair_key => since,
            _ => {
                self.pair_since = Some((pair_key, now_ns));
                now_ns
            }
        };
        if lidar_index.is_none() {
            let waited = now_ns.saturating_sub(waited_since);
            if waited < self.lidar_wait_ns {
                return Poll::WaitingForLidar(Duration::from_nanos(self.lidar_wait_ns - waited));
            }
        }
        // Everything older than the chosen parts is superseded.
        let left = self.take_at(Stream::Left, li, dropped);
        let right = self.take_at(Stream::Right, ri, dropped);
        let lidar = lidar_index.map(|i| self.take_at(Stream::Lidar, i, dropped));
        self.last_processed = Some(self.key(&left));
        self.pair_since = None;
        // Scans older than the processed capture can never match anything now.
        while self.pending[Stream::Lidar as usize].front().is_some_and(|p| self.is_stale(p)) {
            let part = self.pending[Stream::Lidar as usize].pop_front().expect("non-empty");
            dropped(Stream::Lidar, DropReason::Superseded, part);
        }
        Poll::Ready(FrameSet { left, right, lidar, complete_ns: now_ns })
    }

    /// Parts currently waiting, per stream.
    #[cfg(test)]
    pub fn pending(&self, stream: Stream) -> usize {
        self.pending[stream as usize].len()
    }

    /// Drops everything waiting (e.g. on shutdown), handing each part to `dropped`.
    pub fn clear(&mut self, dropped: &mut impl FnMut(Stream, DropReason, Part<T>)) {
        for &stream in Stream::ALL {
            while let Some(part) = self.pending[stream as usize].pop_front() {
                dropped(stream, DropReason::Superseded, part);
            }
        }
    }

    fn key(&self, part: &Part<T>) -> (u64, u64) {
        (part.frame_id, part.stamp_ns)
    }

    fn matches(&self, a: &Part<T>, b: &Part<T>) -> bool {
        match self.match_by {
            MatchBy::FrameId => a.frame_id == b.frame_id,
            MatchBy::Stamp { tolerance_ms } => {
                let tol = (tolerance_ms * 1e6) as u64;
                a.stamp_ns.abs_diff(b.stamp_ns) <= tol
            }
        }
    }

    /// Index of the part of `stream` matching the left part at `left_index`.
    fn matching_index(&self, stream: Stream, left_index: usize) -> Option<usize> {
        let left = &self.pending[Stream::Left as usize][left_index];
        self.pending[stream as usize].iter().rposition(|p| self.matches(left, p))
    }

    /// The newest left/right pair that matches.
    fn newest_pair(&self) -> Option<(usize, usize)> {
        let lefts = &self.pending[Stream::Left as usize];
        (0..lefts.len()).rev().find_map(|li| self.matching_index(Stream::Right, li).map(|ri| (li, ri)))
    }

    /// Removes the part at `index`, dropping everything older in that stream as superseded.
    fn take_at(
        &mut self,
        stream: Stream,
        index: usize,
        dropped: &mut impl FnMut(Stream, DropReason, Part<T>),
    ) -> Part<T> {
        let queue = &mut self.pending[stream as usize];
        for _ in 0..index {
            let part = queue.pop_front().expect("index within queue");
            dropped(stream, DropReason::Superseded, part);
        }
        queue.pop_front().expect("index within queue")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn part(frame_id: u64, stamp_ms: u64) -> Part<&'static str> {
        Part { frame_id, stamp_ns: stamp_ms * MS, value: "" }
    }

    type Drops = Vec<(Stream, DropReason, u64)>;

    fn sync(match_by: MatchBy) -> FrameSync<&'static str> {
        FrameSync::new(match_by, Duration::from_millis(20), Duration::from_secs(3600))
    }

    fn push(
        s: &mut FrameSync<&'static str>,
        stream: Stream,
        p: Part<&'static str>,
        drops: &mut Drops,
    ) -> bool {
        s.push(stream, p, &mut |st, r, p| drops.push((st, r, p.frame_id)))
    }

    fn poll(s: &mut FrameSync<&'static str>, now_ms: u64, drops: &mut Drops) -> Poll<&'static str> {
        s.poll(now_ms * MS, &mut |st, r, p| drops.push((st, r, p.frame_id)))
    }

    #[test]
    fn a_complete_set_matches_by_frame_id() {
        let mut s = sync(MatchBy::FrameId);
        let mut drops = Drops::new();
        push(&mut s, Stream::Left, part(1, 100), &mut drops);
        assert!(matches!(poll(&mut s, 100, &mut drops), Poll::Idle));
        push(&mut s, Stream::Lidar, part(1, 99), &mut drops);
        push(&mut s, Stream::Right, part(1, 101), &mut drops);
        let Poll::Ready(set) = poll(&mut s, 102, &mut drops) else { panic!("expected a set") };
        assert_eq!((set.left.frame_id, set.right.frame_id), (1, 1));
        assert_eq!(set.lidar.map(|l| l.frame_id), Some(1));
        assert!(drops.is_empty(), "{drops:?}");
    }

    #[test]
    fn missing_lidar_waits_then_runs_unguided() {
        let mut s = sync(MatchBy::FrameId);
        let mut drops = Drops::new();
        push(&mut s, Stream::Left, part(7, 100), &mut drops);
        push(&mut s, Stream::Right, part(7, 100), &mut drops);
        let Poll::WaitingForLidar(left) = poll(&mut s, 100, &mut drops) else { panic!() };
        assert_eq!(left, Duration::from_millis(20));
        let Poll::WaitingForLidar(left) = poll(&mut s, 115, &mut drops) else { panic!() };
        assert_eq!(left, Duration::from_millis(5));
        let Poll::Ready(set) = poll(&mut s, 121, &mut drops) else { panic!() };
        assert!(set.lidar.is_none());
        // The scan arriving late is stale, and counted.
        push(&mut s, Stream::Lidar, part(7, 100), &mut drops);
        assert_eq!(drops, vec![(Stream::Lidar, DropReason::Stale, 7)]);
    }

    #[test]
    fn the_newest_complete_set_wins_and_older_parts_are_counted() {
        let mut s = sync(MatchBy::FrameId);
        let mut drops = Drops::new();
        for id in [1, 2] {
            push(&mut s, Stream::Left, part(id, id * 100), &mut drops);
            push(&mut s, Stream::Right, part(id, id * 100), &mut drops);
            push(&mut s, Stream::Lidar, part(id, id * 100), &mut drops);
        }
        let Poll::Ready(set) = poll(&mut s, 300, &mut drops) else { panic!() };
        assert_eq!(set.left.frame_id, 2);
        drops.sort_by_key(|d| d.0 as u8);
        assert_eq!(
            drops,
            vec![
                (Stream::Left, DropReason::Superseded, 1),
                (Stream::Right, DropReason::Superseded, 1),
                (Stream::Lidar, DropReason::Superseded, 1)
            ]
        );
        assert!(Stream::ALL.iter().all(|st| s.pending(*st) == 0));
    }

    #[test]
    fn frame_ids_going_backwards_are_stale() {
        let mut s = sync(MatchBy::FrameId);
        let mut drops = Drops::new();
        push(&mut s, Stream::Left, part(5, 100), &mut drops);
        push(&mut s, Stream::Right, part(5, 100), &mut drops);
        push(&mut s, Stream::Lidar, part(5, 100), &mut drops);
        assert!(matches!(poll(&mut s, 100, &mut drops), Poll::Ready(_)));
        push(&mut s, Stream::Left, part(3, 90), &mut drops);
        push(&mut s, Stream::Right, part(5, 200), &mut drops);
        assert_eq!(drops, vec![(Stream::Left, DropReason::Stale, 3), (Stream::Right, DropReason::Stale, 5)]);
        // Within one stream, a capture older than the newest waiting one is stale too.
        push(&mut s, Stream::Left, part(9, 300), &mut drops);
        push(&mut s, Stream::Left, part(10, 250), &mut drops);
        assert_eq!(drops.last(), Some(&(Stream::Left, DropReason::Stale, 10)));
    }

    #[test]
    fn a_restarted_producer_starts_a_new_sequence() {
        let mut s = sync(MatchBy::FrameId);
        let mut drops = Drops::new();
        for &stream in Stream::ALL {
            push(&mut s, stream, part(500, 100), &mut drops);
        }
        assert!(matches!(poll(&mut s, 100, &mut drops), Poll::Ready(_)));
        // Ids restart at 0 but stamps are newer: a restart, not stale.
        assert!(push(&mut s, Stream::Left, part(0, 400), &mut drops));
        assert!(push(&mut s, Stream::Right, part(0, 400), &mut drops));
        assert!(push(&mut s, Stream::Lidar, part(0, 399), &mut drops));
        let Poll::Ready(set) = poll(&mut s, 401, &mut drops) else { panic!() };
        assert_eq!(set.left.frame_id, 0);
        assert!(drops.is_empty(), "{drops:?}");
    }

    #[test]
    fn a_flood_of_one_stream_is_bounded() {
        let mut s = sync(MatchBy::FrameId);
        let mut drops = Drops::new();
        for id in 0..10 {
            push(&mut s, Stream::Left, part(id, id), &mut drops);
        }
        assert_eq!(s.pending(Stream::Left), FrameSync::<&str>::MAX_PENDING);
        assert_eq!(drops.len(), 10 - FrameSync::<&str>::MAX_PENDING);
        assert!(drops.iter().all(|d| d.1 == DropReason::Overflow));
    }

    #[test]
    fn stamps_match_within_the_tolerance() {
        let mut s = sync(MatchBy::Stamp { tolerance_ms: 5.0 });
        let mut drops = Drops::new();
        // Ids disagree (independent drivers); stamps decide.
        push(&mut s, Stream::Left, part(10, 1000), &mut drops);
        push(&mut s, Stream::Right, part(77, 1008), &mut drops);
        assert!(matches!(poll(&mut s, 1010, &mut drops), Poll::Idle), "8 ms apart is no pair");
        push(&mut s, Stream::Right, part(78, 1003), &mut drops);
        assert!(drops.iter().any(|d| d.2 == 78 && d.1 == DropReason::Stale), "older than the waiting right");
        push(&mut s, Stream::Left, part(11, 1100), &mut drops);
        push(&mut s, Stream::Right, part(79, 1102), &mut drops);
        push(&mut s, Stream::Lidar, part(3, 1097), &mut drops);
        let Poll::Ready(set) = poll(&mut s, 1103, &mut drops) else { panic!() };
        assert_eq!((set.left.frame_id, set.right.frame_id, set.lidar.unwrap().frame_id), (11, 79, 3));
    }

    /// A part that never finds partners (here a left image stamped far ahead, as a driver
    /// on another clock would send) blocks every later part of its stream as stale only until
    /// it expires; then frames flow again.
    #[test]
    fn a_part_without_partners_expires_instead_of_wedging_its_stream() {
        let mut s = FrameSync::new(MatchBy::FrameId, Duration::from_millis(20), Duration::from_millis(500));
        let mut drops = Drops::new();
        push(&mut s, Stream::Left, part(1, 900), &mut drops);
        push(&mut s, Stream::Left, part(2, 100), &mut drops);
        assert_eq!(drops, vec![(Stream::Left, DropReason::Stale, 2)]);
        assert!(matches!(poll(&mut s, 1000, &mut drops), Poll::Idle));
        // Past its age (capture 900 ms + 500 ms) it is dropped, and the stream is unblocked.
        assert!(matches!(poll(&mut s, 1401, &mut drops), Poll::Idle));
        assert_eq!(drops.last(), Some(&(Stream::Left, DropReason::Expired, 1)));
        assert_eq!(s.pending(Stream::Left), 0);
        push(&mut s, Stream::Left, part(3, 1390), &mut drops);
        push(&mut s, Stream::Right, part(3, 1390), &mut drops);
        push(&mut s, Stream::Lidar, part(3, 1390), &mut drops);
        assert!(matches!(poll(&mut s, 1402, &mut drops), Poll::Ready(set) if set.left.frame_id == 3));
    }

    #[test]
    fn parts_older_than_the_maximum_age_are_expired_on_every_stream() {
        let mut s = FrameSync::new(MatchBy::FrameId, Duration::from_millis(20), Duration::from_millis(100));
        let mut drops = Drops::new();
        push(&mut s, Stream::Right, part(7, 10), &mut drops);
        push(&mut s, Stream::Lidar, part(8, 50), &mut drops);
        assert!(matches!(poll(&mut s, 111, &mut drops), Poll::Idle));
        assert_eq!(drops, vec![(Stream::Right, DropReason::Expired, 7)]);
        assert!(matches!(poll(&mut s, 151, &mut drops), Poll::Idle));
        assert_eq!(drops.last(), Some(&(Stream::Lidar, DropReason::Expired, 8)));
    }
}
