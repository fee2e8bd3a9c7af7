//! `graft-sim`: writes a synthetic dataset in KITTI's object layout and reports the rate.

use anyhow::{bail, Context, Result};
use clap::Parser;
use graft_dataset::{rng_seed, viz, DatasetError, Frame, KittiWriter, Sparsity};
use graft_sim::{CameraConfig, SceneConfig, Simulator};
use std::path::PathBuf;
use std::time::Instant;

/// Render synthetic stereo + LiDAR frames with exact ground truth into a KITTI-layout folder
/// (image_2, image_3, velodyne, calib, disp_occ_0, disp_noc_0, depth, velodyne_ring).
#[derive(Debug, Parser)]
#[command(version)]
struct Args {
    /// Output folder (created if missing).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Number of frames.
    #[arg(long, default_value_t = 10)]
    frames: u64,
    /// Dataset seed: frame i of seed S is always the same.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Index of the first frame (frames are named by index, 000000.png, ...).
    #[arg(long, default_value_t = 0)]
    start: u64,
    /// Image width (the cameras are rescaled to keep KITTI's field of view).
    #[arg(long, default_value_t = 1242)]
    width: u32,
    /// Image height.
    #[arg(long, default_value_t = 375)]
    height: u32,
    /// Gaussian lens blur σ in pixels (0 = sharp).
    #[arg(long, default_value_t = 0.0)]
    blur: f32,
    /// No sensor noise, gain differences or vignetting.
    #[arg(long)]
    clean: bool,
    /// Render only, write nothing (measures the generation rate).
    #[arg(long)]
    no_write: bool,
    /// Also write pre-computed LiDAR guidance for these sparsity settings (comma-separated:
    /// uniform:N, beams:N, full; e.g. `uniform:300,beams:4`) to sparse_*/ (uint16 disparity
    /// × 256), drawn with the same code the evaluation uses.
    #[arg(long, value_delimiter = ',')]
    guidance: Vec<Sparsity>,
    /// Also save a preview PNG of the first frame (left image, ground-truth disparity,
    /// LiDAR overlay, stacked).
    #[arg(long)]
    preview: Option<PathBuf>,
    /// Width of the preview in pixels (default: the image width).
    #[arg(long)]
    preview_width: Option<u32>,
}

fn main() -> Result<()> {
    let args = Args::parse();
    if args.out.is_none() && !args.no_write {
        bail!("--out DIR is required unless --no-write is given");
    }
    let mut config =
        SceneConfig::default().with_seed(args.seed).with_size(args.width, args.height).with_blur(args.blur);
    if args.clean {
        config = config.with_camera(CameraConfig { blur_sigma: args.blur, ..CameraConfig::clean() });
    }
    let sim = Simulator::new(config).context("invalid configuration")?;
    let writer = match (&args.out, args.no_write) {
        (Some(out), false) => {
            Some(KittiWriter::create(out).with_context(|| format!("creating {}", out.display()))?)
        }
        _ => None,
    };

    let started = Instant::now();
    let cpu_started = process_cpu_seconds();
    let mut render_s = 0.0;
    let mut points = 0usize;
    let mut pending = None;
    // A bar on a terminal only (indicatif hides itself otherwise: scripts and logs get the summary).
    let bar = indicatif::ProgressBar::new(args.frames);
    if let Ok(style) =
        indicatif::ProgressStyle::with_template("[{bar:30}] {pos}/{len} frames, {elapsed}, eta {eta}")
    {
        bar.set_style(style.progress_chars("#>."));
    }
    for index in args.start..args.start + args.frames {
        // Render frame i while frame i-1 is being written.
        let (frame, written) = rayon::join(
            || {
                let t = Instant::now();
                (sim.render(index), t.elapsed().as_secs_f64())
            },
            || match (&writer, pending.take()) {
                (Some(w), Some(f)) => write_frame(w, &f, &args),
                _ => Ok(()),
            },
        );
        written.context("writing a frame")?;
        let (frame, secs) = frame;
        render_s += secs;
        points += frame.scan.len();
        if index == args.start {
            if let Some(path) = &args.preview {
                viz::save_png(path, &viz::preview(&frame, args.preview_width))
                    .with_context(|| format!("writing {}", path.display()))?;
            }
        }
        pending = Some(frame);
        bar.inc(1);
    }
    if let (Some(w), Some(f)) = (&writer, pending.take()) {
        write_frame(w, &f, &args).context("writing a frame")?;
    }
    bar.finish_and_clear();
    let total = started.elapsed().as_secs_f64();
    let cpu = process_cpu_seconds().zip(cpu_started).map(|(end, start)| end - start);
    let n = args.frames.max(1) as f64;
    println!(
        "{} frames of {}x{} (seed {}), {:.0} LiDAR points/frame: {:.2} frames/s{} ({:.1} ms/frame rendering, {} rayon threads)",
        args.frames,
        args.width,
        args.height,
        args.seed,
        points as f64 / n,
        n / total,
        if writer.is_some() { " including writing" } else { " (render only)" },
        1e3 * render_s / n,
        rayon::current_num_threads(),
    );
    if let Some(cpu) = cpu {
        // On a shared machine the wall rate depends on the neighbours; CPU time does not.
        println!(
            "CPU time {:.1} ms/frame: {:.2} frames/s if {} idle cores were ours",
            1e3 * cpu / n,
            rayon::current_num_threads() as f64 * n / cpu,
            rayon::current_num_threads()
        );
    }
    if let Some(out) = &args.out {
        if writer.is_some() {
            println!("wrote {}", out.display());
        }
    }
    Ok(())
}

/// Writes a frame and the requested guidance (uniform samples seeded by dataset seed and
/// frame name, so they are reproducible).
fn write_frame(writer: &KittiWriter, frame: &Frame, args: &Args) -> Result<(), DatasetError> {
    writer.write(frame)?;
    for setting in &args.guidance {
        let sparse = setting.sample(frame, rng_seed(args.seed, &frame.name));
        writer.write_sparse(&frame.name, *setting, &sparse)?;
    }
    Ok(())
}

/// User + system CPU time of this process (all threads), from `/proc/self/stat` (Linux;
/// `None` elsewhere). Clock ticks are 1/100 s on Linux.
fn process_cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    // Fields after the parenthesised command name: state is field 3, utime 14, stime 15.
    let rest = stat.rsplit_once(')')?.1;
    let fields: Vec<&str> = rest.split_whitespace().collect();
    let ticks = |i: usize| fields.get(i - 3)?.parse::<f64>().ok();
    Some((ticks(14)? + ticks(15)?) / 100.0)
}
