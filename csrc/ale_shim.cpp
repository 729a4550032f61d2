// A small C interface to ALE's C++ `ALEInterface`, so Rust binds plain functions.
//
// Every entry point catches C++ exceptions: an exception must not unwind into Rust.
// Errors are returned as a non-zero code or a null pointer, with the message copied into
// the caller's buffer.
#include <cstdint>
#include <cstring>
#include <exception>
#include <string>
#include <vector>

#include "ale/ale_interface.hpp"
#include "ale/common/Log.hpp"

namespace {
struct Handle {
    ale::ALEInterface ale;
    std::vector<unsigned char> gray;
    std::string snapshot;
};

void copy_message(const char* msg, char* err, size_t cap) {
    if (err == nullptr || cap == 0) return;
    std::strncpy(err, msg, cap - 1);
    err[cap - 1] = '\0';
}
}  // namespace

extern "C" {

// 1 when ALE knows `rom` (by its MD5), 0 when it does not, -1 with a message on error.
// Checked before loading, since ALE ends the process on a file it cannot emulate.
int32_t drl_ale_supported(const char* rom, char* err, size_t cap) {
    try {
        return ale::ALEInterface::isSupportedROM(rom).has_value() ? 1 : 0;
    } catch (const std::exception& e) {
        copy_message(e.what(), err, cap);
    } catch (...) {
        copy_message("unknown ALE error", err, cap);
    }
    return -1;
}

// Loads `rom` into a new emulator with ALE's own sticky actions and frame skip turned
// off: delayrl applies both itself, from its own seeded generator.
void* drl_ale_new(const char* rom, int32_t seed, char* err, size_t cap) {
    try {
        ale::Logger::setMode(ale::Logger::Error);
        auto* h = new Handle();
        h->ale.setInt("random_seed", seed);
        h->ale.setFloat("repeat_action_probability", 0.0f);
        h->ale.setInt("frame_skip", 1);
        h->ale.setInt("max_num_frames_per_episode", 0);
        h->ale.loadROM(rom);
        // A snapshot does not hold all of the emulator's state, and what it lacks differs
        // between a freshly loaded emulator and one that has restored a snapshot and run
        // frames since (measured: restored into the two kinds, one snapshot and the same
        // actions gave other RAM two steps later). A reset and a burn-in of restores and
        // frames at load puts every emulator in the second kind, so the emulators of a pool
        // are interchangeable; tests/atari_learning.rs checks paths against each other.
        h->ale.reset_game();
        {
            ale::ALEState start = h->ale.cloneState(false);
            for (int i = 0; i < 20; ++i) h->ale.act(ale::PLAYER_A_NOOP);
            h->ale.restoreState(start);
            for (int i = 0; i < 20; ++i) h->ale.act(ale::PLAYER_A_NOOP);
            h->ale.restoreState(start);
        }
        const auto& screen = h->ale.getScreen();
        h->gray.resize(screen.width() * screen.height());
        return h;
    } catch (const std::exception& e) {
        copy_message(e.what(), err, cap);
    } catch (...) {
        copy_message("unknown ALE error", err, cap);
    }
    return nullptr;
}

void drl_ale_free(void* h) { delete static_cast<Handle*>(h); }

// One emulator frame under `action` (an ALE action id); returns the frame's reward.
int32_t drl_ale_act(void* h, int32_t action) {
    try {
        return static_cast<Handle*>(h)->ale.act(static_cast<ale::Action>(action));
    } catch (...) {
        return 0;
    }
}

int32_t drl_ale_game_over(void* h) { return static_cast<Handle*>(h)->ale.game_over(false) ? 1 : 0; }

void drl_ale_reset(void* h) {
    try {
        static_cast<Handle*>(h)->ale.reset_game();
    } catch (...) {
    }
}

int32_t drl_ale_lives(void* h) { return static_cast<Handle*>(h)->ale.lives(); }

// Writes up to `cap` minimal-action ids to `out`; returns how many there are.
size_t drl_ale_minimal_actions(void* h, int32_t* out, size_t cap) {
    auto actions = static_cast<Handle*>(h)->ale.getMinimalActionSet();
    for (size_t i = 0; i < actions.size() && i < cap; ++i) out[i] = static_cast<int32_t>(actions[i]);
    return actions.size();
}

void drl_ale_screen_size(void* h, size_t* height, size_t* width) {
    const auto& screen = static_cast<Handle*>(h)->ale.getScreen();
    *height = screen.height();
    *width = screen.width();
}

// Copies the grayscale screen (height × width bytes) into `out`.
void drl_ale_screen_gray(void* h, uint8_t* out) {
    auto* handle = static_cast<Handle*>(h);
    handle->ale.getScreenGrayscale(handle->gray);
    std::memcpy(out, handle->gray.data(), handle->gray.size());
}

// Copies the screen's palette indices (height × width bytes) into `out`: with the table of
// drl_ale_gray_palette, delayrl converts them itself, faster than ALE's per-pixel colour
// arithmetic, which was about 7% of an Atari step.
void drl_ale_screen_raw(void* h, uint8_t* out) {
    const auto& screen = static_cast<Handle*>(h)->ale.getScreen();
    std::memcpy(out, screen.getArray(), screen.width() * screen.height());
}

// Writes ALE's grayscale value of each of the 256 palette indices into `out`. ALE's palette
// stores each colour at an even index and its gray at the odd index after it, and its
// grayscale screen reads the gray of pixel value p at p + 1 (`getGrayscale(p)`); screen
// pixels are always even. `getRGB(i | 1)` reads that same entry for every even i, and an
// entry in bounds for every odd one (`getGrayscale(255)` would read one past the table).
void drl_ale_gray_palette(void* h, uint8_t* out) {
    auto& palette = static_cast<Handle*>(h)->ale.theOSystem->colourPalette();
    for (int i = 0; i < 256; ++i) out[i] = static_cast<uint8_t>(palette.getRGB(i | 1) & 0xFF);
}

// Serialises the emulator state, without the ALE random generator, into the handle;
// returns its length and points `*data` at it (valid until the next call).
size_t drl_ale_clone(void* h, const uint8_t** data) {
    auto* handle = static_cast<Handle*>(h);
    try {
        handle->snapshot = handle->ale.cloneState(false).serialize();
    } catch (...) {
        handle->snapshot.clear();
    }
    *data = reinterpret_cast<const uint8_t*>(handle->snapshot.data());
    return handle->snapshot.size();
}

// Restores a state written by drl_ale_clone (of the same ROM); 0 on success.
int32_t drl_ale_restore(void* h, const uint8_t* data, size_t len, char* err, size_t cap) {
    try {
        ale::ALEState state(std::string(reinterpret_cast<const char*>(data), len));
        static_cast<Handle*>(h)->ale.restoreState(state);
        return 0;
    } catch (const std::exception& e) {
        copy_message(e.what(), err, cap);
    } catch (...) {
        copy_message("unknown ALE error", err, cap);
    }
    return 1;
}

}  // extern "C"
