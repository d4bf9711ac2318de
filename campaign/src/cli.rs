//! `PROGRAM campaign plan|run|task|status|collect`: the command line, shared by every program
//! that links the engine with its [`Runner`].

use std::path::{Path, PathBuf};

use clap::{Args, Subcommand, ValueEnum};

use crate::plan::{plan, Planned};
use crate::slurm::{submit, SubmitOptions};
use crate::spec::Campaign;
use crate::status::{status, TaskState};
use crate::store::{short, Store};
use crate::task::{execute, stop_on_signals, Outcome, Runner};
use crate::CampaignError;

/// Campaigns: sweeps of tasks, run locally or on a Slurm cluster.
#[derive(Debug, Args)]
pub struct CampaignArgs {
    #[command(subcommand)]
    command: CampaignCommand,
}

#[derive(Debug, Subcommand)]
enum CampaignCommand {
    /// Expand a campaign file into a task table in a directory (idempotent).
    Plan(PlanArgs),
    /// Run the tasks that have no result, here or as Slurm job arrays.
    Run(RunArgs),
    /// Run one task (what each Slurm array task does); exit 75 after a checkpoint.
    Task(TaskArgs),
    /// Done / failed / pending / queued / running, with each failed task's reason.
    Status(StatusArgs),
    /// Statistics, fits and figures of the results, per grid point and model variant.
    Collect(CollectArgs),
}

#[derive(Debug, Args)]
struct PlanArgs {
    /// The campaign file (TOML).
    file: PathBuf,
    /// The campaign directory to create (or that holds this campaign already).
    #[arg(long)]
    dir: PathBuf,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum Executor {
    /// On this machine's cores.
    Local,
    /// As Slurm job arrays (`sbatch`).
    Slurm,
}

#[derive(Debug, Args)]
struct RunArgs {
    /// The campaign directory.
    dir: PathBuf,
    /// Where the tasks run.
    #[arg(long, value_enum, default_value = "local")]
    executor: Executor,
    /// Local: tasks at once (default: the cores).
    #[arg(long)]
    jobs: Option<usize>,
    /// Slurm: at most this many array tasks at once (`--array=…%M`).
    #[arg(long)]
    array_limit: Option<usize>,
    /// Slurm: `--partition`.
    #[arg(long)]
    partition: Option<String>,
    /// Slurm: `--time` per task (default: the campaign's resources.time_limit).
    #[arg(long)]
    time: Option<String>,
    /// Slurm: `--account`.
    #[arg(long)]
    account: Option<String>,
    /// Slurm: `--qos`.
    #[arg(long)]
    qos: Option<String>,
    /// Slurm: write the sbatch scripts, do not submit.
    #[arg(long)]
    dry_run: bool,
}

#[derive(Debug, Args)]
struct TaskArgs {
    /// The campaign directory.
    dir: PathBuf,
    /// The task id (row of the task table, from 0).
    id: usize,
}

#[derive(Debug, Args)]
struct StatusArgs {
    /// The campaign directory.
    dir: PathBuf,
    /// Print JSON.
    #[arg(long)]
    json: bool,
    /// Do not ask Slurm (only the directory's files).
    #[arg(long)]
    no_slurm: bool,
}

#[derive(Debug, Args)]
struct CollectArgs {
    /// The campaign directory.
    dir: PathBuf,
    /// Write the figures (PNG and SVG) here.
    #[arg(long)]
    plots: Option<PathBuf>,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

fn open(dir: &Path) -> Result<(Store, crate::store::Meta), CampaignError> {
    let store = Store::at(dir);
    let meta = store.meta()?;
    Ok((store, meta))
}

/// Run a `campaign` command with `runner`; returns the exit status.
pub fn main(args: CampaignArgs, runner: &dyn Runner) -> Result<u8, CampaignError> {
    match args.command {
        CampaignCommand::Plan(a) => {
            let c = Campaign::load(&a.file)?;
            match plan(&c, &a.dir, runner)? {
                Planned::New { tasks, fingerprint } => println!(
                    "planned {tasks} tasks of {} ({}) in {}",
                    c.file.name,
                    short(&fingerprint),
                    a.dir.display()
                ),
                Planned::Unchanged { tasks, fingerprint } => println!(
                    "{} holds this campaign already: {tasks} tasks ({}), nothing changed",
                    a.dir.display(),
                    short(&fingerprint)
                ),
            }
            Ok(0)
        }
        CampaignCommand::Task(a) => {
            let (store, meta) = open(&a.dir)?;
            let stop = stop_on_signals()?;
            let outcome = execute(&store, &meta, a.id, runner, &stop)?;
            match &outcome {
                Outcome::Done { wall_s } => eprintln!("task {} done in {wall_s:.1} s", a.id),
                Outcome::AlreadyDone => eprintln!("task {} has a result already", a.id),
                Outcome::Interrupted { progress } => eprintln!(
                    "task {} stopped with a checkpoint at {progress} periods: run it again to resume",
                    a.id
                ),
                Outcome::Stopped => eprintln!(
                    "task {} stopped without a checkpoint: run it again to start it over",
                    a.id
                ),
                Outcome::Failed(m) => eprintln!("task {} failed: {m}", a.id),
            }
            Ok(outcome.exit_code())
        }
        CampaignCommand::Run(a) => match a.executor {
            Executor::Local => run_local(&a, runner),
            Executor::Slurm => {
                // The array tasks start in another working directory: absolute paths.
                let dir =
                    std::fs::canonicalize(&a.dir).map_err(|e| CampaignError::io(&a.dir, e))?;
                let (store, meta) = open(&dir)?;
                let program = std::env::current_exe()
                    .and_then(std::fs::canonicalize)
                    .map_err(|e| CampaignError::Other(format!("finding this program: {e}")))?;
                let opts = SubmitOptions {
                    array_limit: a.array_limit,
                    partition: a.partition.clone(),
                    time: a.time.clone(),
                    account: a.account.clone(),
                    qos: a.qos.clone(),
                    dry_run: a.dry_run,
                };
                let s = submit(&store, &meta, &program, &opts)?;
                for j in &s.jobs {
                    println!(
                        "submitted job {} ({} tasks): {}",
                        j.job_id,
                        j.tasks.len(),
                        j.script.display()
                    );
                }
                if a.dry_run {
                    for p in &s.scripts {
                        println!("wrote {} (not submitted: --dry-run)", p.display());
                    }
                }
                if a.dry_run {
                    println!(
                        "{} tasks: {} done, {} queued or running already, {} to submit (--dry-run: nothing submitted)",
                        meta.tasks, s.done, s.active, s.submitted
                    );
                } else {
                    println!(
                        "{} tasks: {} done, {} queued or running already, {} submitted now",
                        meta.tasks, s.done, s.active, s.submitted
                    );
                }
                Ok(0)
            }
        },
        CampaignCommand::Status(a) => {
            let (store, meta) = open(&a.dir)?;
            let st = status(&store, &meta, !a.no_slurm)?;
            if a.json {
                println!(
                    "{}",
                    serde_json::to_string(&st).map_err(|e| CampaignError::Other(e.to_string()))?
                );
            } else {
                println!(
                    "{}: {} tasks — {} done, {} failed, {} running, {} queued, {} pending",
                    st.name, st.tasks, st.done, st.failed, st.running, st.queued, st.pending
                );
                for (id, s) in &st.not_done {
                    match s {
                        TaskState::Failed { reason } => println!("  task {id}: failed: {reason}"),
                        TaskState::Running { job } => println!("  task {id}: running ({job})"),
                        TaskState::Queued { job, reason } => {
                            println!("  task {id}: queued ({job}, {reason})")
                        }
                        TaskState::Pending {
                            checkpoint: Some(p),
                        } => println!("  task {id}: pending, checkpoint at {p} periods"),
                        TaskState::Pending { checkpoint: None } | TaskState::Done => {}
                    }
                }
            }
            Ok(0)
        }
        CampaignCommand::Collect(a) => {
            let (store, meta) = open(&a.dir)?;
            let c = crate::collect::collect(&store, &meta)?;
            if let Some(dir) = &a.plots {
                for p in crate::collect::plot(&c, dir)? {
                    eprintln!("wrote {}", p.display());
                }
            }
            if a.json {
                println!(
                    "{}",
                    serde_json::to_string(&c).map_err(|e| CampaignError::Other(e.to_string()))?
                );
            } else {
                print!("{}", crate::collect::text(&c));
            }
            Ok(0)
        }
    }
}

fn run_local(a: &RunArgs, runner: &dyn Runner) -> Result<u8, CampaignError> {
    let (store, meta) = open(&a.dir)?;
    let stop = stop_on_signals()?;
    let progress = |id: usize, o: &Outcome| match o {
        Outcome::Done { wall_s } => eprintln!("task {id} done ({wall_s:.1} s)"),
        Outcome::Interrupted { progress } => {
            eprintln!("task {id} stopped with a checkpoint at {progress} periods")
        }
        Outcome::Stopped => eprintln!("task {id} stopped without a checkpoint (starts over)"),
        Outcome::Failed(m) => eprintln!("task {id} failed: {m}"),
        Outcome::AlreadyDone => {}
    };
    let r = crate::local::run_local(&store, &meta, runner, a.jobs, &stop, &progress)?;
    println!(
        "{} tasks: {} done now, {} done before, {} failed, {} stopped with a checkpoint, {} stopped to start over, {} not started",
        meta.tasks,
        r.done,
        r.already_done,
        r.failed.len(),
        r.interrupted,
        r.stopped,
        r.not_started
    );
    for (id, m) in &r.failed {
        println!("  task {id} failed: {m}");
    }
    if stop.load(std::sync::atomic::Ordering::Relaxed) {
        return Ok(75);
    }
    Ok(if r.failed.is_empty() { 0 } else { 1 })
}
