//! Helpers shared by integration tests (each test file includes this with `mod common;`).

/// xorshift64*: deterministic randomness without a dependency, seeded so a run can be repeated.
pub struct Rng(pub u64);

#[allow(dead_code)] // not every test file uses every helper
impl Rng {
    /// The next 64 random bits.
    pub fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
    /// A number in `0..n` (0 for `n = 0`).
    pub fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
    /// `n` random bytes.
    pub fn bytes(&mut self, n: usize) -> Vec<u8> {
        (0..n).map(|_| self.next() as u8).collect()
    }
}

/// The shipped scenarios (`config/*.toml` but the role maps `roles-*.toml`), sorted.
#[allow(dead_code)] // not every test file uses every helper
pub fn shipped_scenarios() -> Vec<std::path::PathBuf> {
    let mut v: Vec<std::path::PathBuf> = std::fs::read_dir("config")
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| {
            p.extension().is_some_and(|e| e == "toml")
                && !p
                    .file_name()
                    .unwrap()
                    .to_string_lossy()
                    .starts_with("roles-")
        })
        .collect();
    v.sort();
    v
}
