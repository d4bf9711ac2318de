//! Checkpoints: the whole cell as bytes, restored bit for bit, and checked before use.
//!
//! A checkpoint is the cell exactly as it is between two calls (grains, cell list, event
//! queue, prediction caches, plate band, counters, random stream), so that the continuation
//! processes the same events in the same order with the same bits as a run never stopped;
//! nothing is predicted again on restore (re-predicting changes the trajectory at the
//! rounding level). The frame is described at [`Cell::to_bytes`].
//!
//! Decoding never trusts the payload: after the checksum, a decoded cell is checked for
//! structural consistency (every per-grain array of the same length, cell-list links and
//! queue slots in range and consistent, event kinds naming existing grains, the plate motion
//! matching the parameters), then for the physical invariants ([`Cell::check_invariants`]),
//! before it is handed out. The same checks run when a cell is deserialized through serde in
//! any other format.

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use super::cell_list::CellList;
use super::observables::Counters;
use super::plate_band::PlateBand;
use super::queue::{kind, EventQueue};
use super::state::{Grains, Stuck};
use super::wall_motion::WallMotion;
use super::{Boundary, Cell, CellError, DriveKind, PairCand, Parameters, PlateCache};
use crate::wall::PlateImpulse;
use rand_chacha::ChaCha8Rng;

/// Version of the checkpoint layout; bumped whenever a serialized type changes.
pub(crate) const FORMAT: u32 = 2;
/// Magic of a cell checkpoint.
pub(crate) const CELL_MAGIC: [u8; 8] = *b"shkmdcel";
/// Magic of an absorbing-run checkpoint.
pub(crate) const RUN_MAGIC: [u8; 8] = *b"shkmdrun";

const HEADER: usize = 12;
const TRAILER: usize = 4;

/// Frame `value` as a checkpoint with `magic`.
pub(crate) fn encode<T: Serialize>(magic: &[u8; 8], value: &T) -> Vec<u8> {
    let mut out = Vec::with_capacity(1 << 16);
    out.extend_from_slice(magic);
    out.extend_from_slice(&FORMAT.to_le_bytes());
    // Infallible: postcard only fails on a full fixed buffer or a sequence of unknown
    // length, and every serialized type here is a struct, a Vec or an array.
    let mut out =
        postcard::to_extend(value, out).expect("postcard cannot fail on the checkpoint types");
    let crc = crc32fast::hash(&out);
    out.extend_from_slice(&crc.to_le_bytes());
    out
}

/// Check the frame of a checkpoint with `magic` (`what` names it in errors) and decode its
/// payload, without any check of the content.
pub(crate) fn decode<T: DeserializeOwned>(
    magic: &[u8; 8],
    what: &str,
    bytes: &[u8],
) -> Result<T, CellError> {
    let bad = |m: String| CellError::Checkpoint(m);
    if bytes.len() < HEADER + TRAILER {
        return Err(bad(format!(
            "{what} checkpoint truncated: {} bytes, less than its frame",
            bytes.len()
        )));
    }
    if bytes[..8] != magic[..] {
        let other = if bytes[..8] == CELL_MAGIC[..] {
            " (it is a cell checkpoint)"
        } else if bytes[..8] == RUN_MAGIC[..] {
            " (it is an absorbing-run checkpoint)"
        } else {
            ""
        };
        return Err(bad(format!("not a {what} checkpoint{other}")));
    }
    let version = u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]);
    if version != FORMAT {
        return Err(bad(format!(
            "{what} checkpoint format {version}, this build reads format {FORMAT}"
        )));
    }
    let (body, tail) = bytes.split_at(bytes.len() - TRAILER);
    let stored = u32::from_le_bytes([tail[0], tail[1], tail[2], tail[3]]);
    let crc = crc32fast::hash(body);
    if crc != stored {
        return Err(bad(format!(
            "{what} checkpoint checksum mismatch ({crc:08x}, stored {stored:08x}): corrupted or truncated"
        )));
    }
    let (value, rest) = postcard::take_from_bytes(&body[HEADER..])
        .map_err(|e| bad(format!("{what} checkpoint does not decode: {e}")))?;
    if !rest.is_empty() {
        return Err(bad(format!(
            "{what} checkpoint has {} trailing bytes",
            rest.len()
        )));
    }
    Ok(value)
}

/// A cell as decoded, before any check: the fields of [`Cell`] in the same order.
#[derive(Deserialize)]
pub struct CellRepr {
    params: Parameters,
    wall: WallMotion,
    g: Grains,
    cells: CellList,
    queue: EventQueue,
    plate_cache: Vec<PlateCache>,
    band: PlateBand,
    pair_cand: Vec<PairCand>,
    last_pair: Vec<f64>,
    now: f64,
    impulse: PlateImpulse,
    rng: ChaCha8Rng,
    counters: Counters,
    stall_mark: (u64, f64),
    periodic: bool,
    impact_log: Option<Vec<super::PlateImpact>>,
}

impl TryFrom<CellRepr> for Cell {
    type Error = CellError;

    fn try_from(r: CellRepr) -> Result<Self, CellError> {
        let stuck_count = r.g.k.iter().filter(|k| k.stuck != Stuck::Free).count();
        let cell = Cell {
            params: r.params,
            wall: r.wall,
            g: r.g,
            cells: r.cells,
            queue: r.queue,
            plate_cache: r.plate_cache,
            band: r.band,
            pair_cand: r.pair_cand,
            last_pair: r.last_pair,
            now: r.now,
            impulse: r.impulse,
            rng: r.rng,
            counters: r.counters,
            stall_mark: r.stall_mark,
            periodic: r.periodic,
            impact_log: r.impact_log,
            stuck_count,
        };
        cell.check_structure().map_err(CellError::Checkpoint)?;
        cell.check_invariants().map_err(|e| {
            CellError::Checkpoint(format!("restored cell breaks an invariant: {e}"))
        })?;
        Ok(cell)
    }
}

impl Cell {
    /// The whole cell as a checkpoint: restored with [`Cell::from_bytes`], it continues bit
    /// for bit as this one would.
    ///
    /// | bytes | content |
    /// |---|---|
    /// | 8 | magic: `shkmdcel` (a cell; `shkmdrun` for an [`AbsorbingRun`](super::protocols::AbsorbingRun)) |
    /// | 4 | format version, u32 LE (1) |
    /// | … | the state, postcard (f64 as raw little-endian bits: NaN and ∞ sentinels survive) |
    /// | 4 | CRC-32 (IEEE) of everything before it, u32 LE |
    ///
    /// A checkpoint is only read by a build with the same format version; it does not
    /// depend on the platform.
    pub fn to_bytes(&self) -> Vec<u8> {
        encode(&CELL_MAGIC, self)
    }

    /// A cell from a checkpoint of [`Cell::to_bytes`]. Truncated, corrupted or inconsistent
    /// bytes give [`CellError::Checkpoint`] with the reason, never a panic.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, CellError> {
        let repr: CellRepr = decode(&CELL_MAGIC, "cell", bytes)?;
        Cell::try_from(repr)
    }

    /// Everything the event loop indexes or relies on, checked on a decoded cell before
    /// [`Cell::check_invariants`] (which itself indexes the cell list).
    fn check_structure(&self) -> Result<(), String> {
        self.params
            .validate()
            .map_err(|e| format!("restored parameters: {e}"))?;
        let n = self.g.len();
        if n >= kind::FIRST_SPECIAL as usize {
            return Err(format!("{n} grains is too many"));
        }
        let lens = [
            ("spins", self.g.w.len()),
            ("cell indices", self.g.cell.len()),
            ("trajectory versions", self.g.traj_ver.len()),
            ("stuck impulses", self.g.stuck_impulse.len()),
            ("plate cache", self.plate_cache.len()),
            ("pair candidates", self.pair_cand.len()),
            ("last pair times", self.last_pair.len()),
        ];
        for (name, len) in lens {
            if len != n {
                return Err(format!("{len} {name} for {n} grains"));
            }
        }
        if self.periodic != (self.params.boundary == Boundary::Periodic) {
            return Err("periodic flag contradicts the boundary parameter".into());
        }
        self.check_wall()?;
        if !self.now.is_finite() {
            return Err(format!("time {} is not finite", self.now));
        }
        for (i, k) in self.g.k.iter().enumerate() {
            if !k.t.is_finite() || !self.g.w[i].iter().all(|x| x.is_finite()) {
                return Err(format!("grain {i} has a non-finite time or spin"));
            }
        }
        // Stored event kinds are used as grain indices below FIRST_SPECIAL.
        let partner_ok = |k: u32| k < n as u32 || k >= kind::FIRST_SPECIAL;
        if let Some(i) = (0..n).find(|&i| !partner_ok(self.plate_cache[i].kind)) {
            return Err(format!("grain {i}'s plate cache has an invalid kind"));
        }
        if let Some(i) = (0..n).find(|&i| !partner_ok(self.pair_cand[i].kind)) {
            return Err(format!("grain {i}'s pair candidate names a missing grain"));
        }
        let (e0, t0) = self.stall_mark;
        if e0 > self.counters.events || !t0.is_finite() {
            return Err("stall mark is ahead of the event count or not finite".into());
        }
        self.cells
            .check(self.params.lx, self.params.ly, &self.g.cell)?;
        self.queue.check(n)
    }

    /// The plate motion must be the one [`Cell::build`] makes of the parameters.
    fn check_wall(&self) -> Result<(), String> {
        let p = &self.params;
        let same = |a: f64, b: f64| a.to_bits() == b.to_bits();
        let ok = match (p.drive, self.wall) {
            (DriveKind::Biparabolic, WallMotion::Biparabolic { amplitude, period }) => {
                same(amplitude, p.plate_amplitude()) && same(period, p.period())
            }
            (DriveKind::Sinusoid, WallMotion::Sinusoid { amplitude, omega }) => {
                same(amplitude, p.amplitude) && same(omega, p.omega)
            }
            (DriveKind::External, WallMotion::External { start, piece }) => {
                start.is_finite()
                    && piece.duration >= 0.0
                    && piece.duration.is_finite()
                    && piece.z0.is_finite()
                    && piece.v0.is_finite()
                    && piece.a.is_finite()
            }
            _ => false,
        };
        if ok {
            Ok(())
        } else {
            Err(format!(
                "plate motion {:?} does not match the {:?} drive of the parameters",
                self.wall, p.drive
            ))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cell() -> Cell {
        let p = Parameters {
            n: 60,
            lx: 12.0,
            ly: 12.0,
            ..Parameters::paper_md()
        };
        let period = p.period();
        let mut c = Cell::new(p, 4).expect("cell");
        c.advance_to(3.0 * period).expect("advance");
        c
    }

    /// The reason a cell altered by `spoil` is refused with.
    fn refusal(spoil: impl FnOnce(&mut Cell)) -> String {
        let mut c = cell();
        spoil(&mut c);
        match Cell::from_bytes(&encode(&CELL_MAGIC, &c)) {
            Err(CellError::Checkpoint(m)) => m,
            other => panic!("accepted or wrong error: {:?}", other.map(|_| ())),
        }
    }

    #[test]
    fn a_cell_round_trips_to_the_same_bytes() {
        let c = cell();
        let bytes = c.to_bytes();
        assert_eq!(&bytes[..8], b"shkmdcel");
        let back = Cell::from_bytes(&bytes).expect("restore");
        assert_eq!(back.to_bytes(), bytes);
    }

    #[test]
    fn inconsistent_states_are_refused_with_the_reason() {
        type Spoil = Box<dyn FnOnce(&mut Cell)>;
        let cases: Vec<(&str, Spoil)> = vec![
            (
                "spins for 60 grains",
                Box::new(|c| {
                    c.g.w.pop();
                }),
            ),
            ("pair candidate", Box::new(|c| c.pair_cand[3].kind = 600)),
            ("plate cache", Box::new(|c| c.plate_cache[5].kind = 61)),
            (
                "does not match",
                Box::new(|c| {
                    c.wall = WallMotion::Biparabolic {
                        amplitude: 0.07,
                        period: c.params.period(),
                    }
                }),
            ),
            (
                "stall mark",
                Box::new(|c| c.stall_mark.0 = c.counters.events + 1),
            ),
            ("records cell", Box::new(|c| c.g.cell[7] ^= 1)),
            ("listed twice", Box::new(|c| c.cells.spoil_link(8))),
            (
                "missing partner",
                Box::new(|c| c.queue.spoil_partner(2, 60)),
            ),
            ("not the earlier", Box::new(|c| c.queue.spoil_key(9))),
            ("periodic flag", Box::new(|c| c.periodic = false)),
            ("not finite", Box::new(|c| c.now = f64::NAN)),
            ("restored parameters", Box::new(|c| c.params.lz = 2.5)),
            (
                "breaks an invariant",
                Box::new(|c| {
                    let r = c.g.k[0].r;
                    c.g.k[0].r.z = r.z + 0.4 + c.params.lz;
                }),
            ),
        ];
        for (want, spoil) in cases {
            let m = refusal(spoil);
            assert!(m.contains(want), "want {want:?}, got {m:?}");
        }
    }
}
