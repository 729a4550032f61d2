//! A safe handle on one ALE emulator, through our `extern "C"` shim (`csrc/ale_shim.cpp`).
//!
//! The shim turns ALE's own sticky actions and frame skip off: delayrl applies both itself,
//! drawing from its own seeded generator, so that a restored snapshot carries no hidden
//! random state and the same seed always gives the same frames.

use std::ffi::{CString, c_char, c_void};
use std::path::Path;

use crate::error::{Error, Result, config_err};

unsafe extern "C" {
    fn drl_ale_supported(rom: *const c_char, err: *mut c_char, cap: usize) -> i32;
    fn drl_ale_new(rom: *const c_char, seed: i32, err: *mut c_char, cap: usize) -> *mut c_void;
    fn drl_ale_free(h: *mut c_void);
    fn drl_ale_act(h: *mut c_void, action: i32) -> i32;
    fn drl_ale_game_over(h: *mut c_void) -> i32;
    fn drl_ale_reset(h: *mut c_void);
    fn drl_ale_lives(h: *mut c_void) -> i32;
    fn drl_ale_minimal_actions(h: *mut c_void, out: *mut i32, cap: usize) -> usize;
    fn drl_ale_screen_size(h: *mut c_void, height: *mut usize, width: *mut usize);
    fn drl_ale_screen_gray(h: *mut c_void, out: *mut u8);
    fn drl_ale_screen_raw(h: *mut c_void, out: *mut u8);
    fn drl_ale_gray_palette(h: *mut c_void, out: *mut u8);
    fn drl_ale_clone(h: *mut c_void, data: *mut *const u8) -> usize;
    fn drl_ale_restore(h: *mut c_void, data: *const u8, len: usize, err: *mut c_char, cap: usize) -> i32;
}

/// ALE's names of its 18 joystick actions, by action id.
pub const ACTION_NAMES: [&str; 18] = [
    "NOOP",
    "FIRE",
    "UP",
    "RIGHT",
    "LEFT",
    "DOWN",
    "UPRIGHT",
    "UPLEFT",
    "DOWNRIGHT",
    "DOWNLEFT",
    "UPFIRE",
    "RIGHTFIRE",
    "LEFTFIRE",
    "DOWNFIRE",
    "UPRIGHTFIRE",
    "UPLEFTFIRE",
    "DOWNRIGHTFIRE",
    "DOWNLEFTFIRE",
];

/// One emulator with a ROM loaded.
pub struct Emulator {
    handle: *mut c_void,
    height: usize,
    width: usize,
    /// The serialised state the emulator is known to be in (the last one it cloned or
    /// restored, until it acts or resets), so that restoring it again can be skipped.
    holds: Vec<u8>,
    /// Restores that ran (not skipped).
    restores: u64,
    /// ALE's grayscale value of each palette index.
    gray: [u8; 256],
}

// An ALE instance has no thread affinity; it is only ever used through `&mut self`.
unsafe impl Send for Emulator {}

fn message(buf: &[u8]) -> String {
    let end = buf.iter().position(|&b| b == 0).unwrap_or(buf.len());
    String::from_utf8_lossy(&buf[..end]).into_owned()
}

impl Emulator {
    /// Loads `rom`. ALE's seed matters only to ALE's own randomness, which the shim disables;
    /// it is fixed so that nothing varies between runs.
    pub fn load(rom: &Path) -> Result<Self> {
        let path = CString::new(rom.as_os_str().as_encoded_bytes())
            .map_err(|_| config_err("rom", format!("ROM path {} contains a NUL byte", rom.display())))?;
        let mut err = [0u8; 512];
        match unsafe { drl_ale_supported(path.as_ptr(), err.as_mut_ptr().cast(), err.len()) } {
            1 => {}
            0 => {
                return Err(Error::Emulator(format!(
                    "{} is not a ROM ALE supports (unknown MD5): reinstall the ROMs with `bash scripts/setup-ale.sh`",
                    rom.display()
                )));
            }
            _ => return Err(Error::Emulator(format!("ALE could not read {}: {}", rom.display(), message(&err)))),
        }
        let handle = unsafe { drl_ale_new(path.as_ptr(), 0, err.as_mut_ptr().cast(), err.len()) };
        if handle.is_null() {
            return Err(Error::Emulator(format!("ALE could not load {}: {}", rom.display(), message(&err))));
        }
        let (mut height, mut width) = (0, 0);
        unsafe { drl_ale_screen_size(handle, &mut height, &mut width) };
        let mut gray = [0u8; 256];
        unsafe { drl_ale_gray_palette(handle, gray.as_mut_ptr()) };
        Ok(Self { handle, height, width, holds: Vec::new(), restores: 0, gray })
    }
    /// One emulator frame under the ALE action id `action`; its reward.
    pub fn act(&mut self, action: i32) -> i32 {
        self.holds.clear();
        unsafe { drl_ale_act(self.handle, action) }
    }
    /// The game has ended (not a frame cap: the shim sets none).
    pub fn game_over(&self) -> bool {
        unsafe { drl_ale_game_over(self.handle) != 0 }
    }
    /// Restarts the game.
    pub fn reset(&mut self) {
        self.holds.clear();
        unsafe { drl_ale_reset(self.handle) }
    }
    /// Lives left, where the game counts them.
    pub fn lives(&self) -> i32 {
        unsafe { drl_ale_lives(self.handle) }
    }
    /// The game's minimal action set, as ALE action ids.
    pub fn minimal_actions(&self) -> Vec<i32> {
        let mut out = [0i32; 18];
        let n = unsafe { drl_ale_minimal_actions(self.handle, out.as_mut_ptr(), out.len()) };
        out[..n.min(18)].to_vec()
    }
    /// `(height, width)` of the screen (210 × 160).
    pub fn screen_size(&self) -> (usize, usize) {
        (self.height, self.width)
    }
    /// Writes the grayscale screen (`height × width` bytes) into `out`: ALE's palette
    /// indices through ALE's grayscale table, the bytes of [`Emulator::screen_gray_ale`].
    pub fn screen_gray(&self, out: &mut [u8]) {
        self.screen_raw(out);
        for v in out.iter_mut() {
            *v = self.gray[*v as usize];
        }
    }
    /// Writes the screen's palette indices (`height × width` bytes) into `out`; see
    /// [`Emulator::gray_table`].
    pub fn screen_raw(&self, out: &mut [u8]) {
        assert_eq!(out.len(), self.height * self.width, "screen buffer size");
        unsafe { drl_ale_screen_raw(self.handle, out.as_mut_ptr()) }
    }
    /// ALE's grayscale value of each palette index.
    pub fn gray_table(&self) -> &[u8; 256] {
        &self.gray
    }
    /// The grayscale screen as ALE converts it, pixel by pixel (the reference that
    /// [`Emulator::screen_gray`] is tested against).
    pub fn screen_gray_ale(&self, out: &mut [u8]) {
        assert_eq!(out.len(), self.height * self.width, "screen buffer size");
        unsafe { drl_ale_screen_gray(self.handle, out.as_mut_ptr()) }
    }
    /// Appends the emulator state (without ALE's random generator) to `out`.
    pub fn clone_into(&mut self, out: &mut Vec<u8>) {
        let mut data: *const u8 = std::ptr::null();
        let len = unsafe { drl_ale_clone(self.handle, &mut data) };
        if len > 0 {
            let bytes = unsafe { std::slice::from_raw_parts(data, len) };
            out.extend_from_slice(bytes);
            self.holds.clear();
            self.holds.extend_from_slice(bytes);
        }
    }
    /// Restores a state written by [`Emulator::clone_into`] for the same ROM: a no-op when
    /// the emulator is in that state already (it last cloned or restored exactly these bytes
    /// and has not acted since), as on every live step of one environment, where parsing
    /// ALE's text serialisation back cost about 5% of a step.
    pub fn restore(&mut self, state: &[u8]) -> Result<()> {
        if !state.is_empty() && self.holds == state {
            return Ok(());
        }
        self.holds.clear();
        self.restores += 1;
        let mut err = [0u8; 512];
        let rc =
            unsafe { drl_ale_restore(self.handle, state.as_ptr(), state.len(), err.as_mut_ptr().cast(), err.len()) };
        if rc != 0 {
            return Err(Error::Emulator(format!("ALE could not restore a state: {}", message(&err))));
        }
        self.holds.extend_from_slice(state);
        Ok(())
    }
}

impl Emulator {
    /// How many [`Emulator::restore`] calls parsed a state (the others were skipped).
    pub fn restores(&self) -> u64 {
        self.restores
    }
}

impl Drop for Emulator {
    fn drop(&mut self) {
        unsafe { drl_ale_free(self.handle) }
    }
}
