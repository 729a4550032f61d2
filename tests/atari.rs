//! The Atari environment (feature `atari`): ROMs, sticky actions, snapshots, preprocessing,
//! and the delay wrapper on a game.
#![cfg(feature = "atari")]

mod common;

use std::sync::Arc;

use delayrl::atari::ale::Emulator;
use delayrl::atari::preprocess::{FRAME_LEN, Resizer, max_pool, max_pool_gray};
use delayrl::atari::{self, AtariConfig, AtariGame, PAPER_GAMES, StepTrace};
use delayrl::env::{DelayConfig, Delayed, DelayedVectorEnv, Env, Obs, Space, Task};
use delayrl::rng::{RngExt, Stream, seeded};

fn pixels(obs: &Obs) -> &[u8] {
    match obs {
        Obs::Image(f) => &f.pixels,
        other => panic!("not an image: {other}"),
    }
}

fn no_sticky() -> AtariConfig {
    AtariConfig { repeat_action_probability: 0.0, ..AtariConfig::default() }
}

#[test]
fn every_paper_rom_loads_and_steps() {
    for game in PAPER_GAMES {
        let (task, mut env) = atari::make(game, AtariConfig::default()).unwrap();
        assert_eq!(env.observation_space(), Space::Image { shape: [4, 84, 84] });
        assert!(task.num_actions() >= 3 && task.num_actions() <= 18, "{game}: {} actions", task.num_actions());
        let first = env.reset(Some(1));
        assert_eq!(pixels(&first).len(), 4 * FRAME_LEN);
        let mut rng = seeded(3, Stream::Policy);
        let mut distinct = false;
        for _ in 0..60 {
            let s = env.step(rng.random_range(0..task.num_actions())).unwrap();
            assert!(env.observation_space().contains(&s.obs));
            distinct |= pixels(&s.obs) != pixels(&first);
            if s.terminated || s.truncated {
                break;
            }
        }
        assert!(distinct, "{game}: 60 steps never changed the screen");
    }
}

#[test]
fn a_vector_of_games_steps_alike_on_one_thread_and_two() {
    // Sticky actions on: each sub-environment draws from its own generator, whichever
    // thread steps it.
    let run = |threads: usize| {
        let envs = (0..3)
            .map(|_| {
                Delayed::new(atari::make("ms-pacman", AtariConfig::default()).unwrap().1, DelayConfig::constant(2))
            })
            .collect::<Result<Vec<_>, _>>()
            .unwrap();
        let mut v = DelayedVectorEnv::new(envs, threads).unwrap();
        v.reset(Some(4));
        let mut rng = seeded(4, Stream::Policy);
        let mut seen = vec![];
        for _ in 0..40 {
            let actions: Vec<usize> = (0..3).map(|_| rng.random_range(0..v.num_actions())).collect();
            v.step(&actions).unwrap();
            seen.extend(v.steps().map(|s| (pixels(&s.step.state.state).to_vec(), s.step.reward)));
        }
        seen
    };
    let one = run(1);
    assert!(one == run(2), "two threads stepped the games differently");
    // The last round: sub-environments 0 and 1, seeded apart and acting apart.
    let n = one.len();
    assert!(one[n - 3].0 != one[n - 2].0, "sub-environments seeded apart should differ");
}

#[test]
fn unknown_game_is_an_error_naming_the_games() {
    let err = AtariGame::new("not-a-game", AtariConfig::default()).unwrap_err().to_string();
    assert!(err.contains("unknown Atari game") && err.contains("freeway"), "{err}");
    let bad = AtariConfig { repeat_action_probability: 1.5, ..AtariConfig::default() };
    assert!(AtariGame::new("freeway", bad).is_err());
}

#[test]
fn out_of_range_action_and_foreign_state_are_errors() {
    let game = AtariGame::new("freeway", AtariConfig::default()).unwrap();
    let s = game.initial_state(&mut seeded(0, Stream::Env));
    let mut rng = seeded(0, Stream::Env);
    assert!(game.transition(&s, game.num_actions(), &mut rng).is_err());
    assert!(game.transition(&Obs::Discrete(3), 0, &mut rng).is_err());
}

#[test]
fn sticky_repeat_frequency_is_the_configured_probability() {
    // Ask for an action other than the one applied last; the first frame of the step then
    // shows whether the old one was repeated.
    let game = AtariGame::new("ms-pacman", AtariConfig::default()).unwrap();
    let mut env_rng = seeded(11, Stream::Env);
    let mut state = game.initial_state(&mut env_rng);
    let (mut repeats, steps) = (0usize, 10_000);
    let mut trace = StepTrace::default();
    let n = game.num_actions();
    for _ in 0..steps {
        let prev = match &state {
            Obs::Image(f) => *f.snapshot.last().unwrap() as usize,
            _ => unreachable!(),
        };
        let action = (prev + 1 + env_rng.random_range(0..n - 1)) % n;
        let out = game.advance(&state, action, Some(&mut env_rng), Some(&mut trace)).unwrap();
        assert_eq!(trace.previous, prev);
        repeats += (trace.executed[0] == prev) as usize;
        state = if out.terminated { game.initial_state(&mut env_rng) } else { out.next };
    }
    let freq = repeats as f64 / steps as f64;
    assert!((freq - 0.2).abs() <= 0.02, "sticky repeat frequency {freq}");
}

#[test]
fn restored_snapshots_replay_the_same_frames() {
    // A live run (no restores) and a replay from a snapshot in another emulator, with
    // sticky actions off, give identical frames and rewards.
    let live = AtariGame::new("ms-pacman", no_sticky()).unwrap();
    let mut rng = seeded(5, Stream::Env);
    let mut states = vec![live.initial_state(&mut rng)];
    let actions: Vec<usize> = (0..150).map(|_| rng.random_range(0..live.num_actions())).collect();
    let mut rewards = vec![];
    for &a in &actions {
        let out = live.transition(states.last().unwrap(), a, &mut rng).unwrap();
        assert!(!out.terminated);
        rewards.push(out.reward);
        states.push(out.next);
    }
    let replay = AtariGame::new("ms-pacman", no_sticky()).unwrap();
    // Move the replay's emulator somewhere else first, so it must restore.
    let elsewhere = replay.initial_state(&mut seeded(99, Stream::Env));
    replay.most_likely(&elsewhere, 1).unwrap();
    let mut s = states[20].clone();
    for (k, &a) in actions.iter().enumerate().skip(20) {
        let out = replay.most_likely(&s, a).unwrap();
        assert_eq!(pixels(&out.next), pixels(&states[k + 1]), "frame {k}");
        assert_eq!(out.reward, rewards[k]);
        s = out.next;
    }
    assert!(rewards.iter().any(|&r| r > 0.0), "ms-pacman scored nothing in 150 random steps");
}

#[test]
fn restoring_the_state_an_emulator_is_in_is_skipped_and_changes_nothing() {
    use delayrl::atari::ale::Emulator;
    let rom = atari::rom_path("freeway").unwrap();
    let (mut e, mut fresh) = (Emulator::load(&rom).unwrap(), Emulator::load(&rom).unwrap());
    let play = |emu: &mut Emulator| {
        for k in 0..40 {
            emu.act([0, 2, 2, 5][k % 4]);
        }
        let mut s = vec![];
        emu.clone_into(&mut s);
        let mut screen = vec![0u8; emu.screen_size().0 * emu.screen_size().1];
        emu.screen_gray(&mut screen);
        (s, screen)
    };
    let (state, _) = play(&mut e);
    // `e` is in `state`: the restore is skipped, and the next frames are those of an
    // emulator that restored `state` for real.
    e.restore(&state).unwrap();
    assert_eq!(e.restores(), 0, "the restore of the state the emulator is in ran");
    fresh.restore(&state).unwrap();
    assert_eq!(fresh.restores(), 1);
    assert!(play(&mut e) == play(&mut fresh), "skipping the restore changed the frames");
    // Once it has acted, the same bytes are restored for real.
    e.restore(&state).unwrap();
    assert_eq!(e.restores(), 1);
}

#[test]
fn a_game_stepping_its_own_last_state_matches_one_that_restores_it() {
    // `own` steps one trajectory with its one emulator, so every step starts from the state
    // that emulator just wrote (and skips the restore); `other` steps somewhere else before
    // each step, so it must restore. Sticky actions on, the same draws for both, every paper
    // game, episode ends and resets included: the skip keeps "a step depends on its
    // snapshot alone".
    for game in PAPER_GAMES {
        let own = AtariGame::new(game, AtariConfig::default()).unwrap();
        let other = AtariGame::new(game, AtariConfig::default()).unwrap();
        let mut rng = seeded(3, Stream::Env);
        let elsewhere = other.initial_state(&mut seeded(9, Stream::Env));
        let mut s = own.initial_state(&mut rng);
        for t in 0..150 {
            let (a, seed) = ([0, 1, 1, 2][t % 4] % own.num_actions(), rng.random::<u64>());
            other.transition(&elsewhere, 0, &mut seeded(0, Stream::Env)).unwrap();
            let theirs = other.transition(&s, a, &mut seeded(seed, Stream::Env)).unwrap();
            let mine = own.transition(&s, a, &mut seeded(seed, Stream::Env)).unwrap();
            assert!(mine == theirs, "{game} step {t}: the outcomes differ");
            s = if mine.terminated { own.initial_state(&mut rng) } else { mine.next };
        }
    }
}

#[test]
fn sticky_rollouts_from_one_snapshot_differ() {
    let game = Arc::new(AtariGame::new("road-runner", AtariConfig::default()).unwrap());
    let mut rng = seeded(2, Stream::Env);
    let mut root = game.initial_state(&mut rng);
    for _ in 0..60 {
        root = game.transition(&root, 2, &mut rng).unwrap().next;
    }
    let plan: Vec<usize> = (0..25).map(|k| (k * 7) % game.num_actions()).collect();
    let finals: Vec<Vec<u8>> = (0..20)
        .map(|i| {
            let mut r = seeded(100 + i, Stream::Planning);
            let mut s = root.clone();
            for &a in &plan {
                let out = game.transition(&s, a, &mut r).unwrap();
                if out.terminated {
                    break;
                }
                s = out.next;
            }
            pixels(&s).to_vec()
        })
        .collect();
    assert!(finals.iter().any(|f| f != &finals[0]), "20 sticky rollouts were identical");
    // The same generator seed gives the same future: randomness is ours, not the emulator's.
    let again = {
        let mut r = seeded(100, Stream::Planning);
        let mut s = root.clone();
        for &a in &plan {
            s = game.transition(&s, a, &mut r).unwrap().next;
        }
        pixels(&s).to_vec()
    };
    assert_eq!(again, finals[0]);
}

#[test]
fn preprocessing_shapes_and_max_pool() {
    let a: Vec<u8> = (0..210 * 160).map(|i| (i % 256) as u8).collect();
    let b: Vec<u8> = (0..210 * 160).map(|i| 255 - (i % 256) as u8).collect();
    let mut out = vec![0u8; a.len()];
    max_pool(&a, &b, &mut out);
    for i in [0, 1, 127, 128, 255, 1000] {
        assert_eq!(out[i], a[i].max(b[i]));
    }
    // A sprite drawn only on one of the two frames survives the pool.
    let mut odd = vec![0u8; a.len()];
    odd[500] = 200;
    max_pool(&odd, &vec![0u8; a.len()], &mut out);
    assert_eq!(out[500], 200);
    let game = AtariGame::new("freeway", AtariConfig::default()).unwrap();
    let s = game.initial_state(&mut seeded(0, Stream::Env));
    let Obs::Image(f) = &s else { panic!() };
    assert_eq!(f.shape, [4, 84, 84]);
    assert_eq!(f.pixels.len(), 4 * 84 * 84);
    // At reset the stack is four copies of one frame.
    assert!(f.pixels.chunks(FRAME_LEN).all(|c| c == &f.pixels[..FRAME_LEN]));
    // A step pushes one new frame and keeps the newest three.
    let next = game.transition(&s, 1, &mut seeded(0, Stream::Env)).unwrap().next;
    assert_eq!(&pixels(&next)[..3 * FRAME_LEN], &f.pixels[FRAME_LEN..]);
}

#[test]
fn our_grayscale_and_pool_give_ales_bytes_on_every_paper_game() {
    // The screens go through ALE's palette table in Rust; ALE's own conversion, pixel by
    // pixel, is the reference. Over 200 random frames of every paper game, the converted
    // screens, their pool and its resize must equal the old pipeline's (ALE's grayscale,
    // then `max_pool`, then the resize) byte for byte.
    for game in PAPER_GAMES {
        let mut emu = Emulator::load(&atari::rom_path(game).unwrap()).unwrap();
        let (h, w) = emu.screen_size();
        let resizer = Resizer::new(h, w);
        let ids = emu.minimal_actions();
        let mut rng = seeded(5, Stream::Policy);
        let (mut raw, mut older_raw) = (vec![0u8; h * w], vec![0u8; h * w]);
        let (mut ours, mut ales, mut older_ales) = (vec![0u8; h * w], vec![0u8; h * w], vec![0u8; h * w]);
        let (mut pooled, mut pooled_ales) = (vec![0u8; h * w], vec![0u8; h * w]);
        let (mut frame, mut frame_ales, mut tmp) = (vec![0u8; FRAME_LEN], vec![0u8; FRAME_LEN], vec![]);
        let mut distinct = std::collections::HashSet::new();
        for step in 0..200 {
            emu.act(ids[rng.random_range(0..ids.len())]);
            if emu.game_over() {
                emu.reset();
            }
            emu.screen_raw(&mut raw);
            emu.screen_gray(&mut ours);
            emu.screen_gray_ale(&mut ales);
            assert!(ours == ales, "{game}, frame {step}: grayscale differs from ALE's");
            distinct.extend(ales.iter().copied());
            let older = (step > 0).then_some(&older_raw[..]);
            max_pool_gray(emu.gray_table(), &raw, older, &mut pooled);
            if step > 0 {
                max_pool(&ales, &older_ales, &mut pooled_ales);
            } else {
                pooled_ales.copy_from_slice(&ales);
            }
            assert!(pooled == pooled_ales, "{game}, frame {step}: pool differs");
            resizer.resize_with(&pooled, &mut frame, &mut tmp);
            resizer.resize(&pooled_ales, &mut frame_ales);
            assert!(frame == frame_ales, "{game}, frame {step}: resize differs");
            std::mem::swap(&mut raw, &mut older_raw);
            std::mem::swap(&mut ales, &mut older_ales);
        }
        assert!(distinct.len() > 2, "{game}: the screens showed only {} gray levels", distinct.len());
    }
}

/// The newest frame a step from `state` should push, rebuilt apart: a fresh emulator
/// restores the state's snapshot, replays the frames the step's trace says it applied, and
/// pools ALE's own grayscale of the last two frames (or of the one the game ended on).
fn rebuilt_frame(game: &AtariGame, state: &Obs, trace: &StepTrace) -> Vec<u8> {
    let Obs::Image(f) = state else { panic!("not an image") };
    let mut emu = Emulator::load(game.rom()).unwrap();
    emu.restore(&f.snapshot[..f.snapshot.len() - 1]).unwrap();
    let (h, w) = emu.screen_size();
    let n = game.config().frameskip;
    let mut grabbed: Vec<Vec<u8>> = vec![];
    for (k, &a) in trace.executed.iter().enumerate() {
        emu.act(game.ale_actions()[a]);
        if k + 2 >= n || emu.game_over() {
            let mut screen = vec![0u8; h * w];
            emu.screen_gray_ale(&mut screen);
            grabbed.push(screen);
        }
    }
    let newest = grabbed.pop().expect("the last frame is grabbed");
    let mut pooled = newest.clone();
    if let Some(older) = grabbed.pop() {
        max_pool(&newest, &older, &mut pooled);
    }
    let mut frame = vec![0u8; FRAME_LEN];
    Resizer::new(h, w).resize(&pooled, &mut frame);
    frame
}

#[test]
fn a_step_pushes_the_pool_of_its_last_frames_also_when_the_game_ends_inside_it() {
    // Freeway ends on its clock. With an odd frame skip, the end falls before the step's
    // last two frames for some skip; there the step must pool the one frame the game ended
    // on, not a screen left over from an earlier step.
    let mut ended_early = 0;
    for frameskip in [5, 7, 9] {
        let cfg = AtariConfig { frameskip, noop_max: 0, ..no_sticky() };
        let game = AtariGame::new("freeway", cfg).unwrap();
        let mut state = game.initial_state(&mut seeded(0, Stream::Env));
        let mut rng = seeded(9, Stream::Policy);
        for step in 0.. {
            let mut trace = StepTrace::default();
            let a = rng.random_range(0..game.num_actions());
            let out = game.advance(&state, a, None, Some(&mut trace)).unwrap();
            // Every 50th step, and every step near the end, is rebuilt apart.
            if step % 50 == 0 || out.terminated {
                let newest = &pixels(&out.next)[3 * FRAME_LEN..];
                assert!(newest == rebuilt_frame(&game, &state, &trace), "skip {frameskip}, step {step}");
            }
            if out.terminated {
                ended_early += (trace.executed.len() + 2 <= frameskip) as usize;
                break;
            }
            state = out.next;
        }
    }
    assert!(ended_early > 0, "no episode ended before its step's last two frames");
}

#[test]
fn delay_wrapper_on_an_atari_game_shows_the_state_d_steps_late() {
    let d = 5;
    let actions: Vec<usize> = (0..40).map(|k| [1, 1, 2, 0][k % 4]).collect();
    let (_, mut bare) = atari::make("freeway", AtariConfig::default()).unwrap();
    let mut states = vec![bare.reset(Some(7))];
    let mut rewards = vec![];
    let (_, env) = atari::make("freeway", AtariConfig::default()).unwrap();
    let mut delayed = Delayed::new(env, DelayConfig::constant(d).with_fill(delayrl::env::QueueFill::Fixed(0))).unwrap();
    let first = delayed.reset(Some(7));
    assert_eq!(pixels(&first.state), pixels(&states[0]));
    assert_eq!(first.pending_actions, vec![0; d]);
    // The bare env receives the fill first, then the agent's actions.
    let applied: Vec<usize> = std::iter::repeat_n(0, d).chain(actions.iter().copied()).collect();
    for &a in &applied {
        let s = bare.step(a).unwrap();
        states.push(s.obs);
        rewards.push(s.reward);
    }
    for (t, &a) in actions.iter().enumerate() {
        let s = delayed.step(a).unwrap();
        assert_eq!(pixels(&s.state.state), pixels(&states[t + 1]), "step {t}");
        assert_eq!(s.reward, rewards[t]);
        assert_eq!(s.state.pending_actions, applied[t + 1..t + 1 + d].to_vec());
        assert_eq!(s.transitions.iter().map(|tr| tr.action).collect::<Vec<_>>(), [applied[t]]);
    }
}

#[test]
fn tiny_atari_reproduction_writes_rows_figures_and_report_and_resumes() {
    use delayrl::experiment::{Experiment, ReproOptions, Scale, read_rows, reproduce};
    let out = std::env::temp_dir().join(format!("delayrl-atari-repro-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let opts = ReproOptions { only: vec!["atari".into()], ..ReproOptions::new(Scale::Tiny, &out) };
    let found = reproduce(&opts).unwrap();
    let rows = read_rows(&out.join("runs.csv")).unwrap();
    assert_eq!(rows.len(), 6, "1 game x 2 delays x 3 methods");
    assert!(rows.iter().all(|r| r.experiment == Experiment::Atari && r.r == 0.2 && r.episodes >= 1));
    use delayrl::policy::Method;
    for m in [Method::Smbs, Method::DelayedQ, Method::Amdp] {
        for d in [5, 25] {
            assert!(rows.iter().any(|r| r.method == m && r.delay == d), "{m} d={d}");
        }
    }
    for f in [
        "figures/atari.png",
        "figures/atari.svg",
        "atari/freeway/q-star/q.safetensors",
        "atari/freeway/amdp-d25/q.safetensors",
    ] {
        assert!(out.join(f).is_file(), "missing {f}");
    }
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(report.contains("## Atari (sticky actions 0.2)") && report.contains("| freeway | 25 |"), "{report}");
    assert!(found.iter().any(|c| c.id == "atari-smbs-ge-dq" && c.evidence.contains("of 2")));
    // One seed per (game, d): no test, so never a verdict either way.
    assert!(
        found
            .iter()
            .filter(|c| c.id.starts_with("atari-"))
            .all(|c| c.verdict == delayrl::experiment::Verdict::Inconclusive)
    );
    // A second run finds every network and evaluation cached (none is rewritten) and writes
    // the same rows.
    let before = std::fs::read(out.join("runs.csv")).unwrap();
    let cached = common::cache_mtimes(&out);
    assert!(cached.len() >= 12, "3 networks with summaries and 6 evaluations: {}", cached.len());
    reproduce(&opts).unwrap();
    assert_eq!(std::fs::read(out.join("runs.csv")).unwrap(), before);
    assert_eq!(common::cache_mtimes(&out), cached, "a resumed Atari reproduction retrained or re-evaluated");
    // A network whose recorded config is not the current one is retrained, and the cache
    // lines say so (through the CLI, whose stderr carries them). Retrained by the same
    // config, it has the same weights, so its evaluations stay cached.
    let config = out.join("atari/freeway/amdp-d25/config.toml");
    let text = std::fs::read_to_string(&config).unwrap();
    let tampered: String = text
        .lines()
        .map(|l| if l.starts_with("seed = ") { "seed = 99".to_string() } else { l.to_string() })
        .collect::<Vec<_>>()
        .join("\n");
    assert_ne!(tampered.trim(), text.trim(), "no seed line in {text}");
    std::fs::write(&config, tampered).unwrap();
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_delayrl"))
        .args(["reproduce", "--scale", "tiny", "--only", "atari", "--out", out.to_str().unwrap()])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    let atari = out.join("atari").display().to_string();
    assert!(err.contains(&format!("{atari}: 2 networks cached, 1 redone: config changed, 0 new to run")), "{err}");
    assert!(err.contains(&format!("{atari}: 6 evaluations cached, 0 new to run")), "{err}");
    assert_eq!(std::fs::read(out.join("runs.csv")).unwrap(), before);
    assert_eq!(std::fs::read_to_string(&config).unwrap(), text, "the retrained network records the current config");
    std::fs::remove_dir_all(&out).unwrap();
}

#[test]
fn cli_refuses_an_unknown_game_in_one_line() {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_delayrl"))
        .args(["bench-atari", "--game", "no-such-game", "--frames", "10"])
        .output()
        .unwrap();
    let err = String::from_utf8(out.stderr).unwrap();
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(err.contains("unknown Atari game") && err.contains("freeway"), "{err}");
}

#[test]
fn bench_atari_prints_one_json_object_with_json() {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_delayrl"))
        .args(["bench-atari", "--game", "freeway", "--frames", "400", "--frames-only", "--json"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8(out.stdout).unwrap();
    assert_eq!(text.trim().lines().count(), 1, "{text}");
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert_eq!(v["bench"], "atari");
    assert!(v["raw_frames_per_sec"].as_f64().is_some_and(|r| r > 0.0), "{v}");
    assert!(v["wrapped_frames_per_sec"].as_f64().is_some_and(|r| r > 0.0), "{v}");
    // --frames-only measures nothing else, and says so with nulls.
    assert!(v["cnn"].is_null() && v["projected_cpu_hours"].is_null(), "{v}");
}

#[test]
fn cli_refuses_a_file_that_is_not_a_known_rom() {
    // ALE itself would end the process on such a file; we check its MD5 first.
    let dir = std::env::temp_dir().join(format!("delayrl-badrom-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("freeway.bin"), vec![7u8; 4096]).unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_delayrl"))
        .args(["rollout", "--env", "atari-freeway", "--episodes", "1"])
        .env("DELAYRL_ALE_ROMS", &dir)
        .output()
        .unwrap();
    let err = String::from_utf8(out.stderr).unwrap();
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("not a ROM ALE supports") && err.contains("setup-ale.sh"), "{err}");
    assert!(out.stdout.is_empty());
    std::fs::remove_dir_all(&dir).unwrap();
}
