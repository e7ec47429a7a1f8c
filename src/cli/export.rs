//! `synchmr export`: writes a reconstruction (or a sequence folder's ground truth) as glTF, USD,
//! BVH, PLY, TUM or NPZ (glTF, USD and BVH with a Blender import script beside them) through
//! `synchmr::export`, the implementation the app's File ▸ Export uses.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use anyhow::{Context, bail};
use synchmr::export::{ExportOptions, Format, Scene, Up, export};
use synchmr::io::folders::{RECONSTRUCTION_MANIFEST, Reconstruction, SEQUENCE_MANIFEST, Sequence};

#[derive(clap::Args, Debug)]
#[command(
    after_help = "INPUT is a reconstruction folder (`synchmr run --out`), or a sequence folder with ground truth (`synchmr synth`), whose truth is exported.\nA reconstruction is exported in its gravity-aligned world (+Y up, floor at y = 0) when the people gave a floor (stages/place/world.json), else in its SLAM's world. glTF, USD and BVH are +Y up (the world is turned by --up); PLY, TUM and NPZ stay in that world, unturned. glTF, USD and BVH get a Blender script beside them (NAME.EXT.blender.py: `blender --python` it to open the scene ready to play, `-- --fbx OUT.fbx` to write FBX). Details: docs/EXPORT.md.\n\nExamples:\n  synchmr export demo/orbit-out --out orbit.glb\n  synchmr export demo/orbit-out --out orbit.bvh\n  synchmr export demo/orbit --format usda --frames 0:60 --tracks 0 --out truth.usda"
)]
pub struct ExportArgs {
    /// Reconstruction or sequence folder
    pub input: PathBuf,
    /// glb, gltf, usda, bvh, ply, tum or npz (default: from the --out extension)
    #[arg(long)]
    pub format: Option<String>,
    /// Output file (.gltf also writes a .bin beside it; bvh and npz with several tracks write NAME_person_NN.EXT)
    #[arg(long, value_name = "FILE")]
    pub out: PathBuf,
    /// Frames START:END (END exclusive; either may be left out)
    #[arg(long, value_name = "START:END")]
    pub frames: Option<String>,
    /// Track ids to export, comma separated (default: all)
    #[arg(long, value_delimiter = ',')]
    pub tracks: Option<Vec<u32>>,
    /// Most points in the cloud (an even subsample beyond it); 0 leaves the cloud out
    #[arg(long, default_value_t = 2_000_000)]
    pub max_points: usize,
    /// Voxel edge in metres for fusing the cloud; 0 keeps every sampled pixel
    #[arg(long, default_value_t = 0.02)]
    pub voxel: f64,
    /// Every Nth pixel in x and y goes into the cloud
    #[arg(long, default_value_t = 2)]
    pub pixel_stride: u32,
    /// Frames whose depth is fused into the cloud (evenly spaced)
    #[arg(long, default_value_t = 30)]
    pub cloud_frames: usize,
    /// Frame rate of the animation (default: the source's)
    #[arg(long)]
    pub fps: Option<f64>,
    /// A camera frustum every N frames (glTF lines); 0 = none
    #[arg(long, default_value_t = 0)]
    pub frusta: usize,
    /// The world's up axis: +y, -y (an OpenCV camera frame) or +z (default: what the source says)
    #[arg(long, allow_hyphen_values = true)]
    pub up: Option<String>,
    /// Leave out the Blender import script (NAME.EXT.blender.py) beside glTF, USD and BVH files
    #[arg(long)]
    pub no_blender_script: bool,
}

fn parse_frames(s: &str, n: usize) -> anyhow::Result<std::ops::Range<usize>> {
    let Some((a, b)) = s.split_once(':') else {
        bail!("--frames {s:?} must look like START:END, e.g. 0:60")
    };
    let a = if a.trim().is_empty() {
        0
    } else {
        a.trim()
            .parse()
            .with_context(|| format!("--frames {s:?}: bad START"))?
    };
    let b = if b.trim().is_empty() {
        n
    } else {
        b.trim()
            .parse()
            .with_context(|| format!("--frames {s:?}: bad END"))?
    };
    Ok(a..b)
}

/// The format and the export options the arguments ask for, checked.
fn options(a: &ExportArgs) -> anyhow::Result<(Format, ExportOptions)> {
    let format = match &a.format {
        Some(f) => Format::parse(f)
            .with_context(|| format!("unknown --format {f:?}: choose {}", Format::names()))?,
        None => Format::from_path(&a.out).with_context(|| {
            format!(
                "cannot tell the format from {}: give --format ({})",
                a.out.display(),
                Format::names()
            )
        })?,
    };
    let up = match &a.up {
        Some(u) => {
            Some(Up::parse(u).with_context(|| format!("unknown --up {u:?}: choose +y, -y or +z"))?)
        }
        None => None,
    };
    if let Some(fps) = a.fps
        && !(fps.is_finite() && fps > 0.0)
    {
        bail!("--fps {fps} must be a positive number");
    }
    if !(a.voxel.is_finite() && a.voxel >= 0.0) {
        bail!(
            "--voxel {} must be 0 or a positive number of metres",
            a.voxel
        );
    }
    let mut opts = ExportOptions {
        tracks: a.tracks.clone(),
        max_points: a.max_points,
        cloud_frames: a.cloud_frames,
        fps: a.fps,
        frusta_every: a.frusta,
        up,
        blender_script: !a.no_blender_script,
        ..Default::default()
    };
    opts.fuse.voxel_m = a.voxel;
    opts.fuse.pixel_stride = a.pixel_stride.max(1);
    Ok((format, opts))
}

pub fn run(a: ExportArgs) -> anyhow::Result<ExitCode> {
    let (format, mut opts) = options(&a)?;
    let started = Instant::now();
    let scene = if a.input.join(SEQUENCE_MANIFEST).is_file() {
        let seq = Sequence::open(&a.input)?;
        if let Some(f) = &a.frames {
            opts.frames = Some(parse_frames(f, seq.frame_count())?);
        }
        Scene::from_ground_truth(&seq, &opts)?
    } else if a.input.join(RECONSTRUCTION_MANIFEST).is_file() {
        let recon = Reconstruction::open(&a.input)?;
        if let Some(f) = &a.frames {
            opts.frames = Some(parse_frames(f, recon.manifest.frame_count)?);
        }
        Scene::from_reconstruction(&recon, &opts)?
    } else {
        bail!(
            "{}: neither a reconstruction folder ({RECONSTRUCTION_MANIFEST}) nor a sequence folder ({SEQUENCE_MANIFEST})",
            a.input.display()
        );
    };
    let gathered = started.elapsed().as_secs_f64();
    eprintln!("exporting {}", scene.description);
    let summary = export(&scene, format, &a.out)?;
    let total = started.elapsed().as_secs_f64();
    for f in &summary.files {
        println!("wrote {}", f.display());
    }
    println!(
        "{}: {} frames, {} tracks, {} points, {:.1} MiB in {:.2} s (reading and fusing {:.2} s, writing {:.2} s)",
        format.extension(),
        summary.frames,
        summary.tracks,
        summary.points,
        summary.bytes as f64 / (1024.0 * 1024.0),
        total,
        gathered,
        total - gathered
    );
    if summary.max_shape_deviation_m > 1e-3 {
        eprintln!(
            "note: a track's shape varies over its frames; the export uses each track's mean shape (vertices differ by up to {:.1} mm)",
            summary.max_shape_deviation_m * 1e3
        );
    }
    Ok(ExitCode::SUCCESS)
}
