//! `coopmerge render`: the flags of a drawing of a scene file or of an evaluation episode of a
//! run directory; the drawing is `coopmerge::experiment::render`.

use anyhow::Result;
use clap::Args;
use coopmerge::experiment::render::{render_curves, render_run, render_scene};
use coopmerge::model::scene::SceneFile;
use std::path::PathBuf;

#[derive(Args)]
#[command(group = clap::ArgGroup::new("source").required(true).args(["scene", "run", "curves"]))]
pub struct RenderArgs {
    /// a scene file (the `rollout` format)
    #[arg(long)]
    scene: Option<PathBuf>,
    /// a `reproduce` output directory or a `train` run directory
    #[arg(long)]
    run: Option<PathBuf>,
    /// train run directories whose learning curves to draw in one figure (repeatable)
    #[arg(long, value_name = "DIR")]
    curves: Vec<PathBuf>,
    /// evaluation episode of the run to draw (episode e starts from stream (eval seed, e))
    #[arg(long, default_value_t = 0)]
    episode: u64,
    /// with --run of a reproduce directory: which policy (default belief-rl); with --scene and
    /// a .gif: the policy rolled out from the scene, keep or random (default keep)
    #[arg(long)]
    policy: Option<String>,
    /// with --run of a reproduce directory: the training seed index of a learned policy
    #[arg(long, default_value_t = 0)]
    seed_index: usize,
    /// the picture: .png, .svg or .gif
    #[arg(long)]
    out: PathBuf,
}

pub fn run(a: RenderArgs) -> Result<()> {
    if let Some(path) = &a.scene {
        render_scene(&SceneFile::load(path)?, a.policy.as_deref(), &a.out)?;
        eprintln!("wrote {}", a.out.display());
        return Ok(());
    }
    if !a.curves.is_empty() {
        render_curves(&a.curves, &a.out)?;
        eprintln!("wrote {}", a.out.display());
        return Ok(());
    }
    let dir = a
        .run
        .as_ref()
        .expect("clap requires --scene, --run or --curves");
    let stats = render_run(dir, a.episode, a.policy.as_deref(), a.seed_index, &a.out)?;
    eprintln!(
        "wrote {} ({} steps, {})",
        a.out.display(),
        stats.steps,
        if stats.goal {
            "goal"
        } else if stats.collision {
            "collision"
        } else {
            "time-out"
        }
    );
    Ok(())
}
