// The training run for ALE's profile-guided build (scripts/setup-ale.sh): plays each ROM
// given on the command line for FRAMES frames of random actions, with sticky actions,
// ALE's grayscale screen every fourth frame and a snapshot and restore now and then, so
// that gcc sees the paths a delayrl Atari step takes (emulation, the screen, cloneState and
// restoreState). The actions come from a fixed linear congruential generator: the profile,
// not the play, is the point.
#include <cstdio>
#include <cstdlib>
#include <vector>

#include "ale/ale_interface.hpp"
#include "ale/common/Log.hpp"

int main(int argc, char** argv) {
    if (argc < 3) {
        std::fprintf(stderr, "usage: %s FRAMES ROM...\n", argv[0]);
        return 2;
    }
    ale::Logger::setMode(ale::Logger::Error);
    const long frames = std::atol(argv[1]);
    for (int g = 2; g < argc; ++g) {
        ale::ALEInterface ale;
        ale.setInt("random_seed", 0);
        ale.setFloat("repeat_action_probability", 0.2f);
        ale.loadROM(argv[g]);
        const auto actions = ale.getMinimalActionSet();
        std::vector<unsigned char> gray;
        unsigned s = 1;
        for (long f = 0; f < frames; ++f) {
            s = s * 1103515245u + 12345u;
            ale.act(actions[(s >> 16) % actions.size()]);
            if (f % 4 == 3) ale.getScreenGrayscale(gray);
            if (f % 16 == 0) {
                const auto state = ale.cloneState();
                if (f % 64 == 0) ale.restoreState(state);
            }
            if (ale.game_over()) ale.reset_game();
        }
    }
    return 0;
}
