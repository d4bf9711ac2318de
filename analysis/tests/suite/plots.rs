//! Plots: every figure is written as a PNG and an SVG that carry their text.

use analysis::plots::{write_plots, PlotError, PlotFormat};
use analysis::{analyze_with_traces, AnalysisConfig, Gamma, Run, UniformSeries};

use super::util::{rng, telegraph};

#[test]
fn every_figure_is_written_in_both_formats() {
    let mut r = rng(51);
    let runs: Vec<Run> = [2.25, 2.3, 2.35, 2.4]
        .iter()
        .map(|&g| {
            let t = telegraph(&mut r, 5.0, 12, 40.0, 20.0, 10.0, 0.25);
            Run::new(
                format!("Γ = {g}"),
                UniformSeries::new(0.0, 5.0, t.values).unwrap(),
            )
            .with_gamma(Gamma::Constant(g))
        })
        .collect();
    let analysis = analyze_with_traces(
        &runs,
        &AnalysisConfig {
            gamma_windows: 4,
            ..Default::default()
        },
    )
    .unwrap();
    let dir = std::env::temp_dir().join(format!("analysis-plots-{}", std::process::id()));
    let files = write_plots(&analysis, &runs, &dir, &[PlotFormat::Png, PlotFormat::Svg]).unwrap();
    let names: Vec<String> = files
        .iter()
        .map(|f| f.file_name().unwrap().to_string_lossy().into_owned())
        .collect();
    for want in [
        "run00_signal.png",
        "run03_histogram.svg",
        "tau_vs_gamma.png",
        "tau_vs_gamma.svg",
        "sigma_vs_mean.png",
    ] {
        assert!(names.iter().any(|n| n == want), "{want} not in {names:?}");
    }
    let png = std::fs::read(dir.join("run00_signal.png")).unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    let svg = std::fs::read_to_string(dir.join("run00_signal.svg")).unwrap();
    assert!(
        svg.contains("K_c = "),
        "the SVG carries the threshold's label"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn runs_that_do_not_match_the_analysis_are_an_error() {
    let run = Run::new("a", UniformSeries::new(0.0, 5.0, vec![0.0; 100]).unwrap());
    let analysis =
        analyze_with_traces(std::slice::from_ref(&run), &AnalysisConfig::default()).unwrap();
    let e = write_plots(
        &analysis,
        &[],
        std::path::Path::new("/nonexistent"),
        &[PlotFormat::Png],
    )
    .unwrap_err();
    assert!(
        matches!(
            e,
            PlotError::RunMismatch {
                runs: 0,
                analysed: 1
            }
        ),
        "{e:?}"
    );
}
