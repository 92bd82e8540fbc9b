//! `thermoflow pipeline`.
use std::path::PathBuf;

#[derive(clap::Subcommand)]
pub enum Command {
    /// Validates a spec and prints its graph and every parameter with its value, default,
    /// range and doc (no FILE: the built-in trimodal-360).
    Show(ShowArgs),
    /// Prints the pipeline reference in Markdown (docs/pipelines.md): the spec format, the
    /// default pipeline and every operator's parameters with values, defaults and docs.
    Reference,
}

/// Runs the subcommand.
pub fn exec(command: Command) -> anyhow::Result<()> {
    match command {
        Command::Show(a) => show(a),
        Command::Reference => {
            print!("{}", thermoflow::config::pipeline::reference_markdown());
            Ok(())
        }
    }
}

#[derive(clap::Args)]
pub struct ShowArgs {
    /// Pipeline spec (pipelines/*.toml).
    file: Option<PathBuf>,
}

fn show(args: ShowArgs) -> anyhow::Result<()> {
    let ShowArgs { file } = args;
    let (p, source) = match &file {
        Some(f) => (thermoflow::config::pipeline::read_pipeline(f)?, f.display().to_string()),
        None => (thermoflow::config::pipeline::Pipeline::default(), "built in: pipelines/trimodal-360.toml".into()),
    };
    print!("{}", p.show(&source));
    Ok(())
}
