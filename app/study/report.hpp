#pragma once
/// The study report: what `redlab study NAME --out DIR` writes (app/docs/study.md), and the same
/// page for a recorded session (`redlab study --session FILE --out DIR`).
///   DIR/report.md        the Markdown report: setup, results tables, plots, the verdicts on the
///                        brief's conclusions, and how to reproduce the numbers;
///   DIR/summary.csv      one row per point and estimator: variance, bias, ratios to LS;
///   DIR/axes.csv         one row per point, estimator and axis: bias ± SE, variance ± SE, rms;
///   DIR/harmonics.csv    gain and lag per harmonic input (studies with harmonic inputs);
///   DIR/fdi.csv          the detector's alarms and isolations per point;
///   DIR/*.png            the plots, rendered offscreen with VTK.
/// Every file is written to a temporary name and renamed, so an interrupted run leaves whole
/// files or none.

#include <filesystem>
#include <string>
#include <vector>

#include "redlab/estimators/study.hpp"
#include "redlab/estimators/study_claims.hpp"
#include "redlab/rig/session_report.hpp"
#include "redlab/rig/session_study.hpp"

namespace redlab::app {

/// What produced the result, for the report's setup and reproduction sections.
struct StudyProvenance {
  std::string source;        ///< "built-in study ml-vs-ls" or the file path
  std::string header;        ///< the line under the title: "redlab 0.1.0, seed 20" (version_and_seed())
  std::string command;       ///< the command line that reproduces it
  int threads{1};
  double elapsed_s{0.0};
};

/// Writes the CSV tables and report.md into `dir` (created if missing), and the plots unless
/// `plots` is false; returns the files written, report.md first. Throws std::runtime_error
/// naming the file and the reason when one cannot be written (the files already written stay).
std::vector<std::filesystem::path> write_study_report(const estimators::StudyDefinition& study,
                                                      const estimators::StudyResult& result,
                                                      const std::vector<estimators::ClaimVerdict>& verdicts,
                                                      const StudyProvenance& provenance,
                                                      const std::filesystem::path& dir);

/// A recorded session written up as a study (`redlab study --session FILE`, app/docs/study.md
/// "On a recorded session"): the same files with the same columns as write_study_report()'s and
/// report.md with the same sections and plots, one point per table position, from `study` =
/// rig::session_study(report). The setup describes the recording and lists its positions; the
/// measured LS and ML variances stand beside the closed forms of the recording's R and block;
/// fdi.csv leaves empty the figures that need a known fault; the verdicts' section says why a
/// recording gets none. Throws as write_study_report() does.
std::vector<std::filesystem::path> write_session_study_report(const rig::SessionReport& report,
                                                              const rig::SessionStudy& study,
                                                              const StudyProvenance& provenance,
                                                              const std::filesystem::path& dir);

}  // namespace redlab::app
