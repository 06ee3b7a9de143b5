//! A uniform grid over points for radius queries (cells sorted once, looked up by hash).

use std::collections::HashMap;
use std::hash::{BuildHasherDefault, Hasher};

/// A cheap hasher for packed cell keys (the std SipHash costs more than the queries).
#[derive(Default)]
pub struct CellHasher(u64);

impl Hasher for CellHasher {
    fn finish(&self) -> u64 {
        self.0
    }
    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 = (self.0 ^ b as u64).wrapping_mul(0x100_0000_01b3);
        }
    }
    fn write_u64(&mut self, k: u64) {
        // splitmix64 finaliser
        let mut z = k.wrapping_add(0x9e37_79b9_7f4a_7c15);
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        self.0 = z ^ (z >> 31);
    }
}

pub type CellMap<V> = HashMap<u64, V, BuildHasherDefault<CellHasher>>;

/// Packs integer cell coordinates (each within +-2^20) into one key.
#[inline]
pub fn cell_key(i: i32, j: i32, k: i32) -> u64 {
    let m = (1u64 << 21) - 1;
    (((i as i64 + (1 << 20)) as u64 & m) << 42)
        | (((j as i64 + (1 << 20)) as u64 & m) << 21)
        | ((k as i64 + (1 << 20)) as u64 & m)
}

#[inline]
pub fn cell_of(p: [f32; 3], cell: f32) -> [i32; 3] {
    [
        (p[0] / cell).floor() as i32,
        (p[1] / cell).floor() as i32,
        (p[2] / cell).floor() as i32,
    ]
}

/// Points bucketed by cell: `order` holds point indices sorted by cell, `cells` maps a cell to
/// its range in `order`.
pub struct VoxelGrid {
    cell: f32,
    order: Vec<u32>,
    cells: CellMap<(u32, u32)>,
}

impl VoxelGrid {
    /// Buckets `points` (metres) into cubes of side `cell` metres.
    pub fn new(points: &[[f32; 3]], cell: f32) -> Self {
        let mut keyed: Vec<(u64, u32)> = points
            .iter()
            .enumerate()
            .map(|(i, &p)| {
                let c = cell_of(p, cell);
                (cell_key(c[0], c[1], c[2]), i as u32)
            })
            .collect();
        keyed.sort_unstable();
        let mut cells = CellMap::default();
        let mut start = 0usize;
        while start < keyed.len() {
            let key = keyed[start].0;
            let mut end = start + 1;
            while end < keyed.len() && keyed[end].0 == key {
                end += 1;
            }
            cells.insert(key, (start as u32, end as u32));
            start = end;
        }
        VoxelGrid {
            cell,
            order: keyed.into_iter().map(|(_, i)| i).collect(),
            cells,
        }
    }

    /// Calls `f(index)` for every point within `radius` of `centre` (exact distance test).
    pub fn for_each_within(
        &self,
        points: &[[f32; 3]],
        centre: [f32; 3],
        radius: f32,
        mut f: impl FnMut(u32),
    ) {
        let lo = cell_of(
            [centre[0] - radius, centre[1] - radius, centre[2] - radius],
            self.cell,
        );
        let hi = cell_of(
            [centre[0] + radius, centre[1] + radius, centre[2] + radius],
            self.cell,
        );
        let r2 = radius * radius;
        for i in lo[0]..=hi[0] {
            for j in lo[1]..=hi[1] {
                for k in lo[2]..=hi[2] {
                    if let Some(&(s, e)) = self.cells.get(&cell_key(i, j, k)) {
                        for &idx in &self.order[s as usize..e as usize] {
                            let p = points[idx as usize];
                            let d = [p[0] - centre[0], p[1] - centre[1], p[2] - centre[2]];
                            if d[0] * d[0] + d[1] * d[1] + d[2] * d[2] <= r2 {
                                f(idx);
                            }
                        }
                    }
                }
            }
        }
    }
}
