//! Generated data. `trajguide dataset synth`: the expert drives generated tracks in varied conditions (light,
//! floor material, light gradient and shadows, camera height and tilt, frame rate, clutter,
//! occlusion, RGB or YUYV frames, and optionally lens vignetting and tape gaps); every camera
//! frame is preprocessed exactly as on the robot and written with the expert's command.
//! `trajguide dataset survey`: still scenes with exact tape masks ([`survey`](fn@survey)).

use std::fmt::Write as _;
use std::path::PathBuf;

use anyhow::{Result, bail};
use trajguide_core::control::RobotConfig;
use trajguide_core::guide::Guide;
use trajguide_core::preprocess::Grid;
use trajguide_core::tree::Follow;
use trajguide_core::{Config, Preprocessor, TreeSet};
use trajguide_hal_mock::sim::render::Material;
use trajguide_hal_mock::sim::track::Track;
use trajguide_hal_mock::sim::{Expert, SimConfig, World, survey, uniform as rng};

use crate::bounds;
use crate::world::{Lighting, Tape, WorldArgs};

/// Options of `trajguide dataset synth`, as the command line gives them.
#[derive(clap::Args, Clone, Debug)]
pub struct SynthOptions {
    /// Generated tracks.
    #[arg(long, allow_hyphen_values = true, default_value_t = 20, value_parser = bounds::count::<usize>(1, 100_000))]
    pub tracks: usize,
    /// Frames in all (spread over the tracks, at least one a track).
    #[arg(long, allow_hyphen_values = true, default_value_t = 2000, value_parser = bounds::count::<usize>(1, 10_000_000))]
    pub frames: usize,
    /// Light.
    #[arg(long, value_enum, default_value_t = Lighting::Mixed)]
    pub light: Lighting,
    /// Seed of tracks and conditions.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Also write every row mirrored left-right with the angular velocity negated.
    #[arg(long)]
    pub mirror: bool,
    /// Tape colours, used in turn from track to track (each with its built-in tree).
    #[arg(long, value_enum, value_delimiter = ',', default_value = "yellow")]
    pub colors: Vec<Tape>,
    /// Colour tree used for every colour instead of the built-in hand-made ones (e.g. a
    /// learned one).
    #[arg(long)]
    pub tree: Option<PathBuf>,
    /// Damaged tape, vignetting, camera mount (default: drawn per track) and latency on every
    /// track.
    #[command(flatten)]
    pub world: WorldArgs,
    /// Domain randomisation: also draw per track the speed (0.3-1.2 m/s), frame rate (6, 15,
    /// 30), vignetting, tape gaps, latency, camera mount (±20 %), up to 6 occluders, exposure
    /// time (0-30 ms) and drift, and make every third track hard:SEED; overrides the world
    /// options.
    #[arg(long)]
    pub vary: bool,
    /// Output CSV.
    #[arg(long)]
    pub output: PathBuf,
}

/// Appends one dataset row: the grid's cells, the direction and the run number.
pub(crate) fn row(out: &mut String, grid: &Grid, l: f32, a: f32, run: usize, mirror: bool) {
    let (w, h) = (grid.width(), grid.height());
    for y in 0..h {
        for x in 0..w {
            let src = if mirror { w - 1 - x } else { x };
            out.push(if grid.get(src, y) { '1' } else { '0' });
            out.push(',');
        }
    }
    let _ = writeln!(out, "{l},{},{run}", if mirror { -a } else { a });
}

/// Rows (CSV text) for track number `k`.
fn one_track(o: &SynthOptions, k: usize, frames: usize, trees: &TreeSet, tape: [u8; 3]) -> String {
    let mut r = rng(o.seed ^ (k as u64 * 7919));
    let light = o.light.gain(&mut r);
    let fps = [6.0, 10.0, 15.0][(r() * 3.0) as usize % 3];
    let sim = SimConfig {
        tape,
        light,
        fps,
        mount: (0.45 + 0.1 * r(), 35.0 + 10.0 * r()),
        clutter: (r() * 20.0) as usize,
        occlusion: (r() * 4.0) as usize,
        look: trajguide_hal_mock::sim::render::Look {
            material: [Material::Concrete, Material::Wood, Material::Tiles]
                [(r() * 3.0) as usize % 3],
            gradient: 0.4 * r(),
            shadows: (r() * 5.0) as usize,
            no_decoys: false,
        },
        yuyv: r() < 0.5,
        laps: 100,
        seconds: frames as f32 / fps,
        seed: o.seed ^ k as u64,
        ..SimConfig::default()
    };
    let mut sim = o
        .world
        .apply(sim)
        .expect("synth checked the world options, and the drawn mounts are in range");
    let label_robot = RobotConfig::default();
    let mut robot = label_robot;
    let radius = 1.6 + r();
    let track = if o.vary {
        // Its own stream, so the draws above (and the unvaried datasets) stay as they were.
        let mut v = rng(o.seed ^ (k as u64 * 7919) ^ 0x7A41_D000);
        robot.v_max = 0.3 + 0.9 * v();
        sim.fps = [6.0, 15.0, 30.0][(v() * 3.0) as usize % 3];
        sim.seconds = frames as f32 / sim.fps;
        sim.vignette = 0.6 * v();
        sim.gaps = if v() < 0.3 { 0.1 + 0.1 * v() } else { 0.0 };
        sim.latency_s = 0.1 * v();
        let d = SimConfig::default().mount;
        sim.mount = (d.0 * (0.8 + 0.4 * v()), d.1 * (0.8 + 0.4 * v()));
        sim.occlusion = (v() * 6.0) as usize;
        robot.search_s = 3.0;
        // Drawn last, so the draws above stay those of earlier `--vary` datasets.
        crate::world::draw_exposure(&mut sim, &mut v);
        if k.is_multiple_of(3) {
            Track::hard(o.seed.wrapping_add(k as u64))
        } else {
            Track::random(o.seed.wrapping_add(k as u64), radius)
        }
    } else {
        Track::random(o.seed.wrapping_add(k as u64), radius)
    };
    let mut world = World::new(track, sim);
    // The driver is a human-like expert (late and noisy), so the robot also visits poses off
    // the line; every row is labelled by an ideal expert at the pose the frame was taken from,
    // so the network learns how to come back (DART-style noise injection).
    let mut expert = Expert::new(world.track.clone(), world.pose.clone(), robot);
    expert.reaction_s = 0.1 + 0.2 * r();
    expert.noise = 0.4 * r();
    // Labels at the label speeds whatever the driver's speed (`core::guide::LABEL_SPEEDS`).
    let probe = Expert::new(world.track.clone(), world.pose.clone(), label_robot);
    let mut guide: Box<Guide<Expert, 640, 1, 5>> = Box::new(Guide::new(
        Config::new(),
        trees.clone(),
        Follow::Index(0),
        expert,
        robot,
    ));
    let mut pre: Box<Preprocessor<640, 1, 5>> = Box::default();
    let config = Config::new();
    let (w, h) = world.config.image;
    let mut text = String::new();
    let rule = robot.line;
    let mut record = |_: u32, rgb: &[u8]| {
        let Some(grid) = crate::pipeline::grid_of(&mut pre, rgb, (w, h), trees, &config) else {
            return;
        };
        // Only what the network would read: the guide steers only by a grid the line rule
        // calls a line, after clearing what is not line. (Rows of empty or phantom grids were
        // a sixth of a dataset, labels the network cannot predict from its input.)
        let (sight, kept) = rule.track(&grid, true);
        if !sight.is_seen() {
            return;
        }
        let grid = &kept;
        let (l, a) = probe.direction();
        row(&mut text, grid, l, a, k, false);
        if o.mirror {
            row(&mut text, grid, l, a, k, true);
        }
    };
    world.run(&mut guide, &robot, |_| {}, &mut record);
    text
}

/// Runs the command on all cores.
pub fn synth(o: &SynthOptions) -> Result<String> {
    let mut colours = Vec::new();
    for c in &o.colors {
        let trees = match &o.tree {
            Some(p) => crate::assets::read_tree(p)?,
            None => crate::assets::sim_tree(c.name())?,
        };
        colours.push((c.rgb(), trees));
    }
    if colours.is_empty() {
        bail!("--colors needs at least one colour");
    }
    let colours = &colours;
    if o.tracks == 0 || o.frames == 0 {
        bail!("--tracks and --frames must be positive");
    }
    o.world.apply(SimConfig::default())?;
    crate::paths::output(&o.output)?;
    crate::pipeline::Recorded::check_beside(&o.output)?;
    let per_track = o.frames.div_ceil(o.tracks);
    let bar = crate::progress::bar(o.tracks as u64, "dataset");
    let jobs: Vec<usize> = (0..o.tracks).collect();
    let parts = crate::parallel::map(&jobs, |&k| {
        let (tape, trees) = &colours[k % colours.len()];
        let rows = one_track(o, k, per_track, trees, *tape);
        bar.inc(1);
        Ok(rows)
    })?;
    bar.finish_and_clear();
    let mut csv = (0..1024)
        .map(|i| format!("p{i}"))
        .collect::<Vec<_>>()
        .join(",");
    csv.push_str(",linear,angular,run\n");
    let rows: usize = parts.iter().map(|p| p.lines().count()).sum();
    for p in &parts {
        csv.push_str(p);
    }
    crate::atomic::write(&o.output, csv.as_bytes())?;
    // The robot's default preprocessing; the tree of the first colour (one per colour).
    let tree = colours[0].1.trees().first().map_or("", |t| t.name());
    crate::pipeline::Recorded::of(&Config::new(), tree).write_beside(&o.output)?;
    Ok(format!(
        "{rows} rows from {} tracks -> {}\n",
        o.tracks,
        o.output.display()
    ))
}

/// Options of `trajguide dataset survey`, as the command line gives them.
#[derive(clap::Args, Clone, Debug)]
pub struct SurveyOptions {
    /// Tape colour.
    #[arg(long, value_enum, default_value_t = Tape::Yellow)]
    pub color: Tape,
    /// Number of images.
    #[arg(long, allow_hyphen_values = true, default_value_t = 20, value_parser = bounds::count::<usize>(1, 100_000))]
    pub count: usize,
    /// Seed.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// The unvaried images of earlier versions: concrete, default noise, no vignetting, tape
    /// in every view.
    #[arg(long)]
    pub plain: bool,
    /// Light: mixed (a gain of 0.45-1 per image), full (1) or low (0.45), as in `sim --light`.
    #[arg(long, value_enum, default_value_t = Lighting::Mixed)]
    pub light: Lighting,
    /// No decoys: the clutter that would take the tape's hue gets random colours (for scoring
    /// a tree on colours other than the tape's own).
    #[arg(long)]
    pub no_decoys: bool,
    /// Output directory.
    #[arg(long)]
    pub output: PathBuf,
}

/// Renders survey images with their ground-truth line masks (white = line): the input of the
/// threshold trainer. Poses are near the line in varied light, with clutter and occluders;
/// unless `plain`, each image also varies the floor, vignetting, noise and camera mount, and
/// every tenth has no tape in view ([`survey::Survey`]). The last line says what varied.
pub fn survey(o: &SurveyOptions) -> Result<String> {
    let tape = o.color.rgb();
    let light = match o.light {
        Lighting::Mixed => None,
        fixed => Some(fixed.gain(|| 0.0)),
    };
    let survey = survey::Survey {
        plain: o.plain,
        light,
        decoys: !o.no_decoys,
        ..survey::Survey::new(tape, o.seed)
    };
    crate::paths::create_output_dir(&o.output)?;
    let bar = crate::progress::bar(o.count as u64, "survey");
    let mut drawn = Vec::new();
    for i in 0..o.count {
        let (world, variation) = survey.scene(i);
        drawn.extend(variation);
        let (w, h) = world.config.image;
        let (mut rgb, mut mask) = (vec![0u8; w * h * 3], vec![0u8; w * h]);
        world.render(&mut rgb, survey.frame_seed(i));
        world.render_mask(&mut mask);
        let img = image::RgbImage::from_raw(w as u32, h as u32, rgb).expect("sizes agree");
        let m = image::GrayImage::from_raw(w as u32, h as u32, mask).expect("sizes agree");
        crate::pictures::save_png(&img, &o.output.join(format!("survey_{i:04}.png")))?;
        let mut bytes = Vec::new();
        m.write_to(
            &mut std::io::Cursor::new(&mut bytes),
            image::ImageFormat::Png,
        )?;
        crate::atomic::write(&o.output.join(format!("survey_{i:04}_mask.png")), &bytes)?;
        bar.inc(1);
    }
    bar.finish_and_clear();
    let mut text = format!(
        "{} survey images and masks ({} tape) in {}\n",
        o.count,
        o.color,
        o.output.display()
    );
    text.push_str(&if o.plain {
        "plain: concrete floor, noise 6, no vignetting, tape in every view\n".to_owned()
    } else {
        variety(&drawn)
    });
    Ok(text)
}

/// One line: what the varied survey scenes drew.
fn variety(drawn: &[survey::Variation]) -> String {
    if drawn.is_empty() {
        return "varied: nothing drawn\n".to_owned();
    }
    let span = |f: &dyn Fn(&survey::Variation) -> f32| {
        drawn
            .iter()
            .map(f)
            .fold((f32::MAX, f32::MIN), |(lo, hi), x| (lo.min(x), hi.max(x)))
    };
    let count = |m: Material| drawn.iter().filter(|v| v.material == m).count();
    let (l, v, n) = (
        span(&|d| d.light),
        span(&|d| d.vignette),
        span(&|d| d.noise as f32),
    );
    let (mh, mt, c) = (
        span(&|d| d.mount.0),
        span(&|d| d.mount.1),
        span(&|d| d.clutter as f32),
    );
    format!(
        "varied: floors concrete {} wood {} tiles {}; light {:.2}-{:.2}; vignette {:.2}-{:.2}; \
         noise {}-{}; camera {:.2}-{:.2} m, {:.0}-{:.0} deg; {} with tape gaps; {} without \
         tape; clutter {}-{} (a third of the tape's hue)\n",
        count(Material::Concrete),
        count(Material::Wood),
        count(Material::Tiles),
        l.0,
        l.1,
        v.0,
        v.1,
        n.0,
        n.1,
        mh.0,
        mh.1,
        mt.0,
        mt.1,
        drawn.iter().filter(|d| d.gaps > 0.0).count(),
        drawn.iter().filter(|d| !d.tape).count(),
        c.0,
        c.1,
    )
}
