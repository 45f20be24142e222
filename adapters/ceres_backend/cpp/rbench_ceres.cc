// rbench_ceres: rbench's Ceres back-end helper.  A one-shot call runs one whole IRLS method
// (a robust loss, or switchable constraints) on one pose graph; "--serve" keeps the graph
// loaded as a Ceres problem and runs weighted least-squares solves on request, so that
// rbench's Python outer loops (rbench.gnc.run, rbench.adaptive.run: GNC, adaptive Barron)
// drive Ceres with the one implementation every back-end shares.
//
// Usage
//   rbench_ceres GRAPH.g2o SPEC.json OUT.json   (SPEC "-" reads stdin, OUT "-" stdout)
//   rbench_ceres --serve GRAPH.g2o SPEC.json    binary requests on stdin, replies on stdout
//   rbench_ceres --eval-loss NAME [ARGS...] -- S1 [S2 ...]
//       prints "rho rho' rho''" (%.17g) per s, from the same loss objects a solve uses
//   rbench_ceres --version                     "rbench_ceres 5 ceres X.Y.Z" (5: interface)
//
// SPEC (JSON; every key but "loss" optional):
//   {"loss": {"name": "huber", "args": [1.345]},   names and units: losses.h
//    "robust": [edge indices, 0-based in file order],   the others get no loss
//    "residual": "g2o" | "log",                      default g2o (pose_graph.h)
//    "strategy": "irls" | "sc",
//    "switches": {"function": "linear" | "sigmoid", "lower": 0, "upper": 1,
//                 "initial": [...], "prior": [...], "information": [...]}
//                 (strategy "sc": one switch per robust edge, in the order of "robust":
//                 a 1-parameter block clamped to [lower, upper] by its retraction
//                 (ClampedLineManifold, as Vertigo's switches) with a prior residual
//                 sqrt(information) (prior - s); Suenderhauf & Protzel, IROS 2012),
//    "solver": {"algorithm": "lm" | "dogleg", "max_iterations": 100,
//               "function_tolerance": 1e-6, "parameter_tolerance": 1e-8,
//               "gradient_tolerance": 1e-10, "max_time_s": null,
//               "initial_trust_region_radius": 1e4, "threads": 1},
//    "fixed": [vertex ids],       the gauge; absent: the file's FIX lines, else the
//                                  first vertex
//    "progress": false}           true: one line on stderr after every iteration of the
//                                  solve, "rbench_ceres progress " and a JSON object
//                                  {"iteration", "cost", "trust_region_radius"} (the
//                                  adapter relays it to rbench's progress line)
// "max_iterations" is Ceres' max_num_iterations per Solve call (rejected steps included).
// OUT (JSON): ids, poses (rbench order), weights (per edge, file order; 1 off the robust
// set; IRLS: the loss's rho'(s) at the final residual; switchable: Psi(s)), switches
// (strategy "sc": final switch values), iterations (Ceres steps), successful_steps, solves,
// status (converged | max-iterations | timeout | failed), termination, message,
// solver_time_s (wall time of the Solve call), total_time_s (the helper's whole run),
// cost (sum 1/2 rho(s) = Ceres' cost = GTSAM's 1/2 convention), initial_cost, ceres,
// solver_options (the ceres::Solver::Options the solve was given, read back from it:
// minimizer_type, trust_region_strategy_type, linear_solver_type,
// sparse_linear_algebra_library_type, max_num_iterations, function_tolerance,
// parameter_tolerance, gradient_tolerance, initial_trust_region_radius, num_threads,
// max_solver_time_in_seconds; max-mixture adds mixture_function_tolerance, its own test's;
// and residual, as above).
// Exit status: 0 when OUT was written (whatever the solve's status), 2 for bad input
// (one line on stderr: "rbench_ceres: path:line: message"), 1 for anything else.
//
// Serve mode (--serve; "loss", "robust", "strategy" and "solver.max_time_s" of SPEC are
// ignored: every edge carries a WeightLoss).  All numbers little-endian; u32/i32 4 bytes,
// f64 8 bytes; n poses of p = 3 | 7 doubles, m edges, both in file order.
//   ready   "RBCS" u32 version(2) u32 n u32 p u32 m, i64 ids[n]
//   request u32 kind (0 quit, 1 solve, 2 evaluate, 3 options) i32 cap f64 budget_s,
//           f64 poses[n*p] f64 weights[m]
//           solve: from these poses with residual e scaled by sqrt(weights[e]) (edges of
//           weight 0 leave the problem), a fresh Ceres Solve (fresh LM damping); cap > 0:
//           stop after cap accepted steps, cap <= 0: to convergence (max_iterations);
//           budget_s > 0: max_solver_time_in_seconds, <= 0: no limit.
//           evaluate: the poses' x2 only (weights, cap, budget ignored).
//           options: as evaluate, the message the solver_options (JSON, as OUT's) every
//           solve is given (its cap and time limit aside).
//   reply   "RBCR" u32 status (0 converged, 1 max-iterations, 2 timeout, 3 failed)
//           i32 iterations i32 successful_steps f64 solver_s f64 cost u32 message_bytes,
//           f64 poses[n*p] (angles wrapped, quaternions unit with qw >= 0),
//           f64 x2[m] (unweighted squared whitened residuals at those poses), message
// End of stdin or kind 0 ends the helper with status 0; a malformed request is bad input
// (status 2, one line on stderr).
#include <ceres/ceres.h>
#include <ceres/version.h>
#include <glog/logging.h>

#include <nlohmann/json.hpp>

#include <chrono>
#include <cstdio>
#include <fstream>
#include <iostream>
#include <limits>
#include <memory>
#include <set>
#include <string>
#include <vector>

#include "losses.h"
#include "pose_graph.h"

namespace rbench {
namespace {

using json = nlohmann::json;
using Clock = std::chrono::steady_clock;

double Seconds(Clock::time_point a, Clock::time_point b) {
  return std::chrono::duration<double>(b - a).count();
}

// ----------------------------------------------------------------------------- spec
struct SolverSpec {
  std::string algorithm = "lm";
  int max_iterations = 100;
  double function_tolerance = 1e-6;
  double parameter_tolerance = 1e-8;
  double gradient_tolerance = 1e-10;
  double max_time_s = -1.0;  // < 0: none
  double initial_trust_region_radius = 1e4;
  int threads = 1;
};

struct SwitchSpec {
  bool sigmoid = false;
  double lower = 0.0, upper = 1.0;
  std::vector<double> initial, prior, information;
};

struct Spec {
  std::string loss_name = "trivial";
  SwitchSpec switches;
  std::vector<double> loss_args;
  std::vector<long long> robust;
  bool log_residual = false;
  std::string strategy = "irls";
  SolverSpec solver;
  bool has_fixed = false;
  std::vector<long long> fixed;
  bool progress = false;
};

[[noreturn]] void SpecError(const std::string& where, const std::string& msg) {
  throw InputError(where + ": " + msg);
}

void CheckKeys(const std::string& where, const json& obj, const std::set<std::string>& ok,
               const std::string& what) {
  if (!obj.is_object()) SpecError(where, what + " must be a JSON object");
  for (auto it = obj.begin(); it != obj.end(); ++it) {
    if (!ok.count(it.key())) SpecError(where, "unknown key '" + it.key() + "' in " + what);
  }
}

double Number(const std::string& where, const json& v, const std::string& key) {
  if (!v.is_number()) SpecError(where, "'" + key + "' must be a number");
  return v.get<double>();
}

double Positive(const std::string& where, const json& v, const std::string& key) {
  const double x = Number(where, v, key);
  if (!(std::isfinite(x) && x > 0.0)) SpecError(where, "'" + key + "' must be > 0");
  return x;
}

int Count(const std::string& where, const json& v, const std::string& key) {
  if (!v.is_number_integer() || v.get<long long>() < 1 || v.get<long long>() > 1000000000) {
    SpecError(where, "'" + key + "' must be a positive integer");
  }
  return v.get<int>();
}

std::string String(const std::string& where, const json& v, const std::string& key,
                   const std::set<std::string>& allowed) {
  if (!v.is_string() || !allowed.count(v.get<std::string>())) {
    std::string all;
    for (const auto& a : allowed) all += (all.empty() ? "" : ", ") + a;
    SpecError(where, "'" + key + "' must be one of " + all);
  }
  return v.get<std::string>();
}

std::vector<long long> IntList(const std::string& where, const json& v,
                               const std::string& key) {
  if (!v.is_array()) SpecError(where, "'" + key + "' must be a list of integers");
  std::vector<long long> out;
  for (const auto& e : v) {
    if (!e.is_number_integer()) SpecError(where, "'" + key + "' must be a list of integers");
    out.push_back(e.get<long long>());
  }
  return out;
}

Spec ParseSpec(const std::string& path) {
  json j;
  try {
    if (path == "-") {
      j = json::parse(std::cin);
    } else {
      std::ifstream in(path);
      if (!in) throw InputError(path + ": cannot be opened");
      j = json::parse(in);
    }
  } catch (const json::parse_error& e) {
    SpecError(path, std::string("not valid JSON: ") + e.what());
  }
  Spec s;
  CheckKeys(path, j,
            {"loss", "robust", "residual", "strategy", "solver", "fixed", "switches",
             "progress"},
            "the spec");
  if (j.contains("loss")) {
    const json& l = j["loss"];
    CheckKeys(path, l, {"name", "args"}, "'loss'");
    if (!l.contains("name") || !l["name"].is_string()) SpecError(path, "'loss.name' missing");
    s.loss_name = l["name"].get<std::string>();
    if (l.contains("args")) {
      if (!l["args"].is_array()) SpecError(path, "'loss.args' must be a list of numbers");
      for (const auto& a : l["args"]) s.loss_args.push_back(Number(path, a, "loss.args"));
    }
  }
  if (j.contains("robust")) s.robust = IntList(path, j["robust"], "robust");
  if (j.contains("progress")) {
    if (!j["progress"].is_boolean()) SpecError(path, "'progress' must be true or false");
    s.progress = j["progress"].get<bool>();
  }
  if (j.contains("residual")) {
    s.log_residual = String(path, j["residual"], "residual", {"g2o", "log"}) == "log";
  }
  if (j.contains("strategy")) {
    s.strategy = String(path, j["strategy"], "strategy", {"irls", "sc"});
  }
  if (s.strategy == "sc") {
    if (!j.contains("switches")) SpecError(path, "strategy 'sc' needs 'switches'");
    const json& w = j["switches"];
    CheckKeys(path, w, {"function", "lower", "upper", "initial", "prior", "information"},
              "'switches'");
    if (w.contains("function")) {
      s.switches.sigmoid =
          String(path, w["function"], "switches.function", {"linear", "sigmoid"}) == "sigmoid";
    }
    if (w.contains("lower")) s.switches.lower = Number(path, w["lower"], "switches.lower");
    if (w.contains("upper")) s.switches.upper = Number(path, w["upper"], "switches.upper");
    for (const char* key : {"initial", "prior", "information"}) {
      std::vector<double>& v = key == std::string("initial") ? s.switches.initial
                               : key == std::string("prior") ? s.switches.prior
                                                             : s.switches.information;
      if (!w.contains(key) || !w[key].is_array()) {
        SpecError(path, std::string("'switches.") + key + "' must be a list of numbers");
      }
      for (const auto& a : w[key]) v.push_back(Number(path, a, std::string("switches.") + key));
    }
    for (double v : s.switches.information) {
      if (!(v > 0.0)) SpecError(path, "'switches.information' must be positive");
    }
  }
  if (s.strategy == "sc") {
    const size_t k = s.robust.size();
    if (s.switches.initial.size() != k || s.switches.prior.size() != k ||
        s.switches.information.size() != k) {
      SpecError(path, "'switches' lists need one value per robust edge");
    }
  }
  if (j.contains("solver")) {
    const json& o = j["solver"];
    CheckKeys(path, o,
              {"algorithm", "max_iterations", "function_tolerance", "parameter_tolerance",
               "gradient_tolerance", "max_time_s", "initial_trust_region_radius", "threads"},
              "'solver'");
    if (o.contains("algorithm")) {
      s.solver.algorithm = String(path, o["algorithm"], "solver.algorithm", {"lm", "dogleg"});
    }
    if (o.contains("max_iterations")) {
      s.solver.max_iterations = Count(path, o["max_iterations"], "solver.max_iterations");
    }
    if (o.contains("function_tolerance")) {
      s.solver.function_tolerance = Positive(path, o["function_tolerance"], "function_tolerance");
    }
    if (o.contains("parameter_tolerance")) {
      s.solver.parameter_tolerance =
          Positive(path, o["parameter_tolerance"], "parameter_tolerance");
    }
    if (o.contains("gradient_tolerance")) {
      s.solver.gradient_tolerance = Positive(path, o["gradient_tolerance"], "gradient_tolerance");
    }
    if (o.contains("max_time_s") && !o["max_time_s"].is_null()) {
      s.solver.max_time_s = Positive(path, o["max_time_s"], "max_time_s");
    }
    if (o.contains("initial_trust_region_radius")) {
      s.solver.initial_trust_region_radius =
          Positive(path, o["initial_trust_region_radius"], "initial_trust_region_radius");
    }
    if (o.contains("threads")) s.solver.threads = Count(path, o["threads"], "solver.threads");
  }
  if (j.contains("fixed")) {
    s.has_fixed = true;
    s.fixed = IntList(path, j["fixed"], "fixed");
  }
  try {
    MakeLoss(s.loss_name, s.loss_args);  // validate now, with the spec's name in the error
  } catch (const std::invalid_argument& e) {
    SpecError(path, e.what());
  }
  return s;
}

// --------------------------------------------------------------------------- problem
// The pose graph as a ceres::Problem.  One-shot: robust edges get the spec's loss (or a
// switch, strategy "sc"), the others none.  Weighted (serve mode): every edge gets a
// WeightLoss whose weight each request sets, so one problem serves every inner solve of an
// outer loop.  An edge of weight exactly 0 is removed from the problem (and added back
// when its weight turns positive): it contributes nothing, but left in place it stays in
// the sparsity structure, and at 50 % random outliers the fill-in of the Cholesky factor
// then makes every iteration ~10x slower (the NumPy engine likewise drops inactive edges
// from its pattern).
class GraphProblem {
 public:
  GraphProblem(PoseGraph& g, const Spec& spec, bool weighted) : g_(g), spec_(spec) {
    ceres::Problem::Options po;
    po.cost_function_ownership = ceres::DO_NOT_TAKE_OWNERSHIP;
    po.loss_function_ownership = ceres::DO_NOT_TAKE_OWNERSHIP;
    po.manifold_ownership = ceres::DO_NOT_TAKE_OWNERSHIP;
    po.enable_fast_removal = true;
    problem_ = std::make_unique<ceres::Problem>(po);
    if (g.dim == 2) {
      manifold_ = std::make_unique<Se2Manifold>();
    } else {
      manifold_ = std::make_unique<Se3Manifold>();
    }
    switch_manifold_ = std::make_unique<ClampedLineManifold>(spec.switches.lower,
                                                             spec.switches.upper);
    const int m = static_cast<int>(g.edges.size());
    robust_.assign(m, false);
    for (long long k : spec.robust) {
      if (k < 0 || k >= m) {
        throw InputError("spec: robust edge index " + std::to_string(k) + " outside 0.." +
                         std::to_string(m - 1));
      }
      robust_[k] = true;
    }
    if (!weighted && spec.loss_name != "trivial") loss_ = MakeLoss(spec.loss_name, spec.loss_args);
    weight_loss_.resize(m);
    U_.resize(m);
    const bool sc = spec.strategy == "sc";
    switch_of_.assign(m, -1);
    if (sc) {
      switches_ = spec.switches.initial;           // sized once: stable block addresses
      for (size_t k = 0; k < spec.robust.size(); ++k) switch_of_[spec.robust[k]] = k;
    }
    for (int e = 0; e < m; ++e) {
      const Edge& ed = g.edges[e];
      U_[e] = WhiteningFactor(ed, g.dim, spec.log_residual);
      ceres::CostFunction* cf;
      if (switch_of_[e] >= 0) {
        double* sw = &switches_[switch_of_[e]];
        if (g.dim == 2) {
          cf = new ceres::AutoDiffCostFunction<SwitchableEdgeCost<2>, 3, 3, 3, 1>(
              new SwitchableEdgeCost<2>{{ed.z, U_[e], spec.log_residual},
                                        spec.switches.sigmoid});
        } else {
          cf = new ceres::AutoDiffCostFunction<SwitchableEdgeCost<3>, 6, 7, 7, 1>(
              new SwitchableEdgeCost<3>{{ed.z, U_[e], spec.log_residual},
                                        spec.switches.sigmoid});
        }
        costs_.emplace_back(cf);
        blocks_.push_back(problem_->AddResidualBlock(cf, nullptr, g.poses[ed.i].data(),
                                                     g.poses[ed.j].data(), sw));
        const int k = switch_of_[e];
        ceres::CostFunction* pf = new ceres::AutoDiffCostFunction<SwitchPriorCost, 1, 1>(
            new SwitchPriorCost{spec.switches.prior[k],
                                std::sqrt(spec.switches.information[k])});
        costs_.emplace_back(pf);
        problem_->AddResidualBlock(pf, nullptr, sw);
        problem_->SetManifold(sw, switch_manifold_.get());   // clamped to [lower, upper]
        continue;
      }
      if (g.dim == 2) {
        cf = new ceres::AutoDiffCostFunction<EdgeCost<2>, 3, 3, 3>(
            new EdgeCost<2>{ed.z, U_[e], spec.log_residual});
      } else {
        cf = new ceres::AutoDiffCostFunction<EdgeCost<3>, 6, 7, 7>(
            new EdgeCost<3>{ed.z, U_[e], spec.log_residual});
      }
      costs_.emplace_back(cf);
      ceres::LossFunction* loss = nullptr;
      if (weighted) {
        weight_loss_[e] = std::make_unique<WeightLoss>(1.0);
        loss = weight_loss_[e].get();
      } else if (robust_[e]) {
        loss = loss_.get();
      }
      blocks_.push_back(
          problem_->AddResidualBlock(cf, loss, g.poses[ed.i].data(), g.poses[ed.j].data()));
    }
    for (auto& p : g.poses) {
      if (problem_->HasParameterBlock(p.data())) problem_->SetManifold(p.data(), manifold_.get());
    }
    // the gauge
    std::vector<long long> fixed = spec.has_fixed ? spec.fixed : g.fixed_ids;
    if (!spec.has_fixed && fixed.empty()) fixed.push_back(g.ids.front());
    for (long long id : fixed) {
      int k = -1;
      for (size_t v = 0; v < g.ids.size(); ++v) {
        if (g.ids[v] == id) k = static_cast<int>(v);
      }
      if (k < 0) throw InputError("spec: fixed vertex id " + std::to_string(id) + " does not exist");
      if (problem_->HasParameterBlock(g.poses[k].data())) {
        problem_->SetParameterBlockConstant(g.poses[k].data());
      }
      fixed_.push_back(id);
    }
  }

  const std::vector<long long>& fixed() const { return fixed_; }
  int n_edges() const { return static_cast<int>(g_.edges.size()); }

  void SetWeights(const std::vector<double>& w) {
    for (int e = 0; e < n_edges(); ++e) {
      if (!weight_loss_[e]) continue;
      weight_loss_[e]->set_weight(w[e]);
      if (w[e] == 0.0 && blocks_[e] != nullptr) {
        problem_->RemoveResidualBlock(blocks_[e]);
        blocks_[e] = nullptr;
      } else if (w[e] != 0.0 && blocks_[e] == nullptr) {
        const Edge& ed = g_.edges[e];
        blocks_[e] = problem_->AddResidualBlock(costs_[e].get(), weight_loss_[e].get(),
                                                g_.poses[ed.i].data(), g_.poses[ed.j].data());
      }
    }
  }

  // Squared whitened residuals s_e = |f_e|^2 at the current poses.
  std::vector<double> SquaredResiduals() const {
    std::vector<double> s(n_edges());
    for (int e = 0; e < n_edges(); ++e) {
      const Edge& ed = g_.edges[e];
      double f[6] = {0, 0, 0, 0, 0, 0};
      const double* xi = g_.poses[ed.i].data();
      const double* xj = g_.poses[ed.j].data();
      if (g_.dim == 2) {
        EdgeCost<2>{ed.z, U_[e], spec_.log_residual}(xi, xj, f);
      } else {
        EdgeCost<3>{ed.z, U_[e], spec_.log_residual}(xi, xj, f);
      }
      double acc = 0.0;
      for (double v : f) acc += v * v;
      s[e] = acc;
    }
    return s;
  }

  // The IRLS loss's rho(s) rows (robust edges) -- weights rho' and the cost 1/2 sum rho.
  void IrlsRows(const std::vector<double>& s, std::vector<double>* w, double* cost) const {
    w->assign(n_edges(), 1.0);
    double c = 0.0;
    for (int e = 0; e < n_edges(); ++e) {
      if (robust_[e] && loss_) {
        double rho[3];
        loss_->Evaluate(s[e], rho);
        (*w)[e] = rho[1];
        c += 0.5 * rho[0];
      } else {
        c += 0.5 * s[e];
      }
    }
    *cost = c;
  }

  // Switchable constraints: weights Psi(s) and the cost, priors included.
  void SwitchRows(const std::vector<double>& s, std::vector<double>* w, double* cost) const {
    w->assign(n_edges(), 1.0);
    double c = 0.0;
    for (int e = 0; e < n_edges(); ++e) {
      const int k = switch_of_[e];
      if (k < 0) {
        c += 0.5 * s[e];
        continue;
      }
      const double v = switches_[k];
      const double psi = spec_.switches.sigmoid ? 1.0 / (1.0 + std::exp(-v)) : v;
      const double d = spec_.switches.prior[k] - v;
      (*w)[e] = psi;
      c += 0.5 * psi * psi * s[e] + 0.5 * spec_.switches.information[k] * d * d;
    }
    *cost = c;
  }

  const std::vector<double>& switches() const { return switches_; }

  // Max-mixture: 1/2 the sum of the chosen components' constants at the current poses
  // (rbench/switchable.py, "Stopping rule"); false for every other loss.
  bool MixtureConstant(double* constant) const {
    const auto* mm = dynamic_cast<const MaxMixtureLoss*>(loss_.get());
    if (mm == nullptr) return false;
    const std::vector<double> s = SquaredResiduals();
    double c = 0.0;
    for (int e = 0; e < n_edges(); ++e) {
      if (robust_[e]) c += 0.5 * mm->Constant(s[e]);
    }
    *constant = c;
    return true;
  }

  ceres::Problem& problem() { return *problem_; }

 private:
  PoseGraph& g_;
  const Spec& spec_;
  std::unique_ptr<ceres::Problem> problem_;
  std::unique_ptr<ceres::Manifold> manifold_;
  std::unique_ptr<ceres::Manifold> switch_manifold_;  // the switches' domain (sc)
  std::unique_ptr<ceres::LossFunction> loss_;
  std::vector<std::unique_ptr<WeightLoss>> weight_loss_;
  std::vector<std::unique_ptr<ceres::CostFunction>> costs_;
  std::vector<ceres::ResidualBlockId> blocks_;  // nullptr: removed (weight 0)
  std::vector<Eigen::Matrix<double, 6, 6>> U_;
  std::vector<bool> robust_;
  std::vector<long long> fixed_;
  std::vector<int> switch_of_;      // switch index of each edge, -1: none
  std::vector<double> switches_;    // the switch parameter blocks
};

// ---------------------------------------------------------------------------- solving
enum class Status { kConverged, kMaxIterations, kTimeout, kFailed };

const char* StatusName(Status s) {
  switch (s) {
    case Status::kConverged: return "converged";
    case Status::kMaxIterations: return "max-iterations";
    case Status::kTimeout: return "timeout";
    default: return "failed";
  }
}

struct SolveStats {
  int iterations = 0;
  int successful = 0;  // accepted steps
  double time_s = 0.0;
  double cost = std::numeric_limits<double>::quiet_NaN();  // Ceres' final cost
  Status status = Status::kFailed;
  std::string termination;
};

// Stops a solve after `cap` successful steps.  The outer loops' capped inner solves count
// accepted LM steps, as the NumPy engine does (its iterations retry a rejected step inside the
// iteration); Ceres' max_num_iterations counts rejected steps too.
class SuccessfulStepCap final : public ceres::IterationCallback {
 public:
  explicit SuccessfulStepCap(int cap) : cap_(cap) {}
  ceres::CallbackReturnType operator()(const ceres::IterationSummary& it) override {
    if (it.iteration > 0 && it.step_is_successful && ++done_ >= cap_) {
      return ceres::SOLVER_TERMINATE_SUCCESSFULLY;
    }
    return ceres::SOLVER_CONTINUE;
  }

 private:
  int cap_, done_ = 0;
};

// The spec's "progress": one line on stderr after every iteration (header comment), flushed
// so that the adapter can relay it while the solve runs.
class ProgressLines final : public ceres::IterationCallback {
 public:
  ceres::CallbackReturnType operator()(const ceres::IterationSummary& it) override {
    if (it.iteration > 0) {
      const json line = {{"iteration", it.iteration}, {"cost", it.cost},
                         {"trust_region_radius", it.trust_region_radius}};
      std::fprintf(stderr, "rbench_ceres progress %s\n", line.dump().c_str());
      std::fflush(stderr);
    }
    return ceres::SOLVER_CONTINUE;
  }
};

// Max-mixture's relative-cost test (rbench/switchable.py, "Stopping rule"): after an
// accepted step, stop when the decrease is at most `tol` times the cost without the
// components' constants.  Needs update_state_every_iteration (the constants are evaluated
// at the poses); replaces Ceres' function_tolerance, which compares with the whole cost.
class MixtureCostTolerance final : public ceres::IterationCallback {
 public:
  MixtureCostTolerance(const GraphProblem& gp, double tol) : gp_(gp), tol_(tol) {}
  ceres::CallbackReturnType operator()(const ceres::IterationSummary& it) override {
    if (it.iteration == 0 || !it.step_is_successful) return ceres::SOLVER_CONTINUE;
    double constant = 0.0;
    gp_.MixtureConstant(&constant);
    if (std::fabs(it.cost_change) <= tol_ * (it.cost - constant)) {
      fired_ = true;
      return ceres::SOLVER_TERMINATE_SUCCESSFULLY;
    }
    return ceres::SOLVER_CONTINUE;
  }
  bool fired() const { return fired_; }

 private:
  const GraphProblem& gp_;
  double tol_;
  bool fired_ = false;
};

// The ceres::Solver::Options `opt` as set, read back from it (OUT's "solver_options").
json Echo(const ceres::Solver::Options& opt) {
  json j;
  j["minimizer_type"] = ceres::MinimizerTypeToString(opt.minimizer_type);
  j["trust_region_strategy_type"] =
      ceres::TrustRegionStrategyTypeToString(opt.trust_region_strategy_type);
  j["linear_solver_type"] = ceres::LinearSolverTypeToString(opt.linear_solver_type);
  j["sparse_linear_algebra_library_type"] =
      ceres::SparseLinearAlgebraLibraryTypeToString(opt.sparse_linear_algebra_library_type);
  j["max_num_iterations"] = opt.max_num_iterations;
  j["function_tolerance"] = opt.function_tolerance;
  j["parameter_tolerance"] = opt.parameter_tolerance;
  j["gradient_tolerance"] = opt.gradient_tolerance;
  j["initial_trust_region_radius"] = opt.initial_trust_region_radius;
  j["num_threads"] = opt.num_threads;
  j["max_solver_time_in_seconds"] = opt.max_solver_time_in_seconds;
  return j;
}

class Runner {
 public:
  Runner(GraphProblem& gp, const SolverSpec& o) : gp_(gp), o_(o) {}

  // The options every Solve is given, callbacks and time limit aside.  Max-mixture stops on
  // its own relative-cost test (MixtureCostTolerance) instead of function_tolerance.
  void Configure(ceres::Solver::Options* opt) const {
    opt->linear_solver_type = ceres::SPARSE_NORMAL_CHOLESKY;
    opt->sparse_linear_algebra_library_type = ceres::SUITE_SPARSE;
    opt->trust_region_strategy_type =
        o_.algorithm == "dogleg" ? ceres::DOGLEG : ceres::LEVENBERG_MARQUARDT;
    opt->max_num_iterations = o_.max_iterations;
    opt->function_tolerance = o_.function_tolerance;
    if (Mixture()) {
      opt->function_tolerance = 0.0;
      opt->update_state_every_iteration = true;
    }
    opt->parameter_tolerance = o_.parameter_tolerance;
    opt->gradient_tolerance = o_.gradient_tolerance;
    opt->initial_trust_region_radius = o_.initial_trust_region_radius;
    opt->num_threads = o_.threads;
    opt->logging_type = ceres::SILENT;
    opt->minimizer_progress_to_stdout = false;
  }

  // The options of the last Solve (before one: of the next), as Echo reads them.
  json Options() const {
    if (!last_options_.is_null()) return last_options_;
    ceres::Solver::Options opt;
    Configure(&opt);
    return WithMixture(Echo(opt));
  }

  // One ceres::Solve from the current poses, with fresh LM damping
  // (initial_trust_region_radius) and at most `max_time_s` seconds (<= 0: no limit):
  // `successful_cap` <= 0: up to the spec's max_iterations (Ceres counts rejected steps);
  // otherwise until `successful_cap` accepted steps, max_iterations bounding all steps.
  // `progress`: ProgressLines after every iteration.
  SolveStats Solve(int successful_cap, double max_time_s, bool progress = false) {
    SolveStats st;
    ceres::Solver::Options opt;
    Configure(&opt);
    SuccessfulStepCap stop(successful_cap);
    if (successful_cap > 0) opt.callbacks.push_back(&stop);
    ProgressLines lines;
    if (progress) opt.callbacks.push_back(&lines);
    MixtureCostTolerance mixture(gp_, o_.function_tolerance);
    if (Mixture()) opt.callbacks.push_back(&mixture);  // max-mixture: its own test
    if (max_time_s > 0.0) opt.max_solver_time_in_seconds = max_time_s;
    last_options_ = WithMixture(Echo(opt));
    ceres::Solver::Summary sum;
    const auto a = Clock::now();
    ceres::Solve(opt, &gp_.problem(), &sum);
    st.time_s = Seconds(a, Clock::now());
    time_s_ += st.time_s;
    // Ceres' summary counts iteration 0 (the initial evaluation) as a successful step;
    // rbench counts steps, so max_iterations = 1 reports at most 1 (the adapter contract)
    int successful = 0;
    for (const auto& it : sum.iterations) successful += it.iteration > 0 && it.step_is_successful;
    st.iterations = std::max(0, static_cast<int>(sum.iterations.size()) - 1);
    iterations_ += st.iterations;
    successful_ += successful;
    st.successful = successful;
    st.cost = sum.final_cost;
    ++solves_;
    st.termination = std::string(ceres::TerminationTypeToString(sum.termination_type)) + ": " +
                     sum.message;
    if (mixture.fired()) {
      st.termination = "CONVERGENCE: relative decrease of the cost without max-mixture's "
                       "component constants below function_tolerance";
    }
    switch (sum.termination_type) {
      case ceres::CONVERGENCE:
      case ceres::USER_SUCCESS:
        st.status = Status::kConverged;
        break;
      case ceres::NO_CONVERGENCE:
        st.status = sum.message.find("solver time") != std::string::npos
                        ? Status::kTimeout
                        : Status::kMaxIterations;
        break;
      default:
        st.status = Status::kFailed;
    }
    last_ = st;
    return st;
  }

  int iterations() const { return iterations_; }
  int successful_steps() const { return successful_; }
  int solves() const { return solves_; }
  double time_s() const { return time_s_; }
  const SolveStats& last() const { return last_; }

 private:
  bool Mixture() const {
    double unused;
    return gp_.MixtureConstant(&unused);
  }
  json WithMixture(json j) const {
    if (Mixture()) j["mixture_function_tolerance"] = o_.function_tolerance;
    return j;
  }

  GraphProblem& gp_;
  const SolverSpec& o_;
  int iterations_ = 0, solves_ = 0, successful_ = 0;
  double time_s_ = 0.0;
  SolveStats last_;
  json last_options_;
};

struct Outcome {
  Status status = Status::kFailed;
  std::string message;
  std::vector<double> weights;
  double cost = 0.0;
};

// One solve: IRLS with the spec's loss, or switchable constraints (`switchable`).
Outcome RunIrls(GraphProblem& gp, Runner& run, bool switchable, double max_time_s,
                bool progress) {
  Outcome out;
  const SolveStats st = run.Solve(0, max_time_s, progress);
  out.status = st.status;
  out.message = st.termination;
  if (switchable) {
    gp.SwitchRows(gp.SquaredResiduals(), &out.weights, &out.cost);
  } else {
    gp.IrlsRows(gp.SquaredResiduals(), &out.weights, &out.cost);
  }
  return out;
}

// ----------------------------------------------------------------------------- output
// The poses as rbench reads them: angles wrapped, quaternions unit with qw >= 0.
std::vector<std::vector<double>> OutputPoses(const PoseGraph& g) {
  std::vector<std::vector<double>> poses;
  for (const auto& p : g.poses) {
    std::vector<double> x = p;
    if (g.dim == 2) {
      x[2] = std::atan2(std::sin(x[2]), std::cos(x[2]));
    } else {
      Eigen::Map<Eigen::Vector4d> q(x.data() + 3);
      q.normalize();
      if (q[3] < 0.0) q = -q;
    }
    poses.push_back(x);
  }
  return poses;
}

json Num(double v) { return std::isfinite(v) ? json(v) : json(nullptr); }

// OUT's "solver_options" (and the serve mode's options reply): the Solver::Options of the
// runner's solves and the residual the problem was built with.
json SolverOptions(const Runner& run, const Spec& spec) {
  json j = run.Options();
  j["residual"] = spec.log_residual ? "log" : "g2o";
  return j;
}

int RunSolve(const std::string& graph_path, const std::string& spec_path,
             const std::string& out_path) {
  const auto t0 = Clock::now();
  Spec spec = ParseSpec(spec_path);
  PoseGraph g = ReadG2o(graph_path);
  const bool sc = spec.strategy == "sc";
  GraphProblem gp(g, spec, false);
  double initial_cost = 0.0;
  {
    std::vector<double> w;
    if (sc) {
      gp.SwitchRows(gp.SquaredResiduals(), &w, &initial_cost);
    } else {
      gp.IrlsRows(gp.SquaredResiduals(), &w, &initial_cost);
    }
  }
  Runner run(gp, spec.solver);
  const Outcome res = RunIrls(gp, run, sc, spec.solver.max_time_s, spec.progress);
  json out;
  out["ids"] = g.ids;
  out["poses"] = OutputPoses(g);
  json weights = json::array();
  for (double v : res.weights) weights.push_back(Num(v));
  out["weights"] = weights;
  out["iterations"] = run.iterations();
  out["successful_steps"] = run.successful_steps();
  out["solves"] = run.solves();
  out["status"] = StatusName(res.status);
  out["termination"] = run.last().termination;
  out["message"] = res.message;
  out["solver_time_s"] = run.time_s();
  out["cost"] = Num(res.cost);
  out["initial_cost"] = Num(initial_cost);
  out["residual"] = spec.log_residual ? "log" : "g2o";
  out["fixed"] = gp.fixed();
  out["ceres"] = CERES_VERSION_STRING;
  out["solver_options"] = SolverOptions(run, spec);
  if (sc) out["switches"] = gp.switches();
  out["total_time_s"] = Seconds(t0, Clock::now());
  const std::string text = out.dump() + "\n";
  if (out_path == "-") {
    std::cout << text << std::flush;
  } else {
    std::ofstream f(out_path);
    if (!(f << text) || !f.flush()) throw std::runtime_error(out_path + ": cannot be written");
  }
  return 0;
}

// ------------------------------------------------------------------------ serve mode
// The framing of the header comment ("Serve mode").  Binary, host order: the adapter runs
// the helper on the same machine, and every supported target is little-endian.
static_assert(sizeof(double) == 8, "f64 framing");

bool ReadAll(void* buf, size_t n) {  // false: end of input before the first byte
  size_t got = std::fread(buf, 1, n, stdin);
  if (got == 0 && n > 0 && std::feof(stdin)) return false;
  if (got != n) throw InputError("serve: request truncated (" + std::to_string(got) + " of " +
                                 std::to_string(n) + " bytes)");
  return true;
}

void WriteAll(const void* buf, size_t n) {
  if (std::fwrite(buf, 1, n, stdout) != n) throw std::runtime_error("serve: cannot write reply");
}

template <typename T>
void Put(T v) { WriteAll(&v, sizeof v); }

int Serve(const std::string& graph_path, const std::string& spec_path) {
  Spec spec = ParseSpec(spec_path);
  PoseGraph g = ReadG2o(graph_path);
  GraphProblem gp(g, spec, true);
  Runner run(gp, spec.solver);
  const uint32_t n = g.poses.size(), p = g.pose_size(), m = g.edges.size();
  WriteAll("RBCS", 4);
  for (uint32_t v : {2u, n, p, m}) Put(v);
  for (long long id : g.ids) Put<int64_t>(id);
  std::fflush(stdout);
  std::vector<double> x(static_cast<size_t>(n) * p), w(m);
  for (;;) {
    uint32_t kind;
    int32_t cap;
    double budget;
    if (!ReadAll(&kind, sizeof kind) || kind == 0) return 0;
    ReadAll(&cap, sizeof cap);
    ReadAll(&budget, sizeof budget);
    ReadAll(x.data(), x.size() * sizeof(double));
    ReadAll(w.data(), w.size() * sizeof(double));
    if (kind < 1 || kind > 3) throw InputError("serve: unknown request kind " + std::to_string(kind));
    for (double v : x) {
      if (!std::isfinite(v)) throw InputError("serve: a start pose is not finite");
    }
    for (uint32_t v = 0; v < n; ++v) std::copy_n(&x[v * p], p, g.poses[v].data());
    SolveStats st;
    st.status = Status::kConverged;
    st.termination = "evaluated";
    if (kind == 1) {
      for (double v : w) {
        if (!(std::isfinite(v) && v >= 0.0)) {
          throw InputError("serve: weights must be finite and >= 0");
        }
      }
      gp.SetWeights(w);
      st = run.Solve(cap, budget);
    }
    const std::vector<double> s = gp.SquaredResiduals();
    if (kind != 1) {
      st.cost = 0.0;
      for (double v : s) st.cost += 0.5 * v;
    }
    if (kind == 3) st.termination = SolverOptions(run, spec).dump();
    const uint32_t status = static_cast<uint32_t>(st.status);
    WriteAll("RBCR", 4);
    Put(status);
    Put<int32_t>(st.iterations);
    Put<int32_t>(st.successful);
    Put(st.time_s);
    Put(st.cost);
    Put<uint32_t>(st.termination.size());
    for (const auto& pose : OutputPoses(g)) WriteAll(pose.data(), p * sizeof(double));
    WriteAll(s.data(), s.size() * sizeof(double));
    WriteAll(st.termination.data(), st.termination.size());
    std::fflush(stdout);
  }
}

int EvalLoss(int argc, char** argv) {
  // --eval-loss NAME [ARGS...] -- S...
  if (argc < 3) throw InputError("usage: rbench_ceres --eval-loss NAME [ARGS...] -- S1 [S2 ...]");
  const std::string name = argv[2];
  std::vector<double> args, s;
  int k = 3;
  for (; k < argc && std::string(argv[k]) != "--"; ++k) {
    args.push_back(detail::ParseDouble("argv", k, argv[k], "loss argument"));
  }
  if (k == argc) throw InputError("--eval-loss: missing '--' before the s values");
  for (++k; k < argc; ++k) {
    const double v = detail::ParseDouble("argv", k, argv[k], "s");
    if (v < 0.0) throw InputError("--eval-loss: s must be >= 0");
    s.push_back(v);
  }
  std::unique_ptr<ceres::LossFunction> loss;
  try {
    loss = MakeLoss(name, args);
  } catch (const std::invalid_argument& e) {
    throw InputError(std::string("--eval-loss: ") + e.what());
  }
  for (double v : s) {
    double rho[3];
    loss->Evaluate(v, rho);
    std::printf("%.17g %.17g %.17g\n", rho[0], rho[1], rho[2]);
  }
  return 0;
}

}  // namespace
}  // namespace rbench

int main(int argc, char** argv) {
  google::InitGoogleLogging(argv[0]);
  FLAGS_logtostderr = true;
  FLAGS_minloglevel = google::GLOG_WARNING;
  try {
    if (argc >= 2 && std::string(argv[1]) == "--version") {
      std::printf("rbench_ceres 5 ceres %s\n", CERES_VERSION_STRING);
      return 0;
    }
    if (argc >= 2 && std::string(argv[1]) == "--eval-loss") return rbench::EvalLoss(argc, argv);
    if (argc == 4 && std::string(argv[1]) == "--serve") return rbench::Serve(argv[2], argv[3]);
    if (argc != 4) {
      std::fprintf(stderr,
                   "usage: rbench_ceres GRAPH.g2o SPEC.json OUT.json | --serve GRAPH.g2o "
                   "SPEC.json | --eval-loss NAME [ARGS...] -- S1 [S2 ...] | --version\n");
      return 2;
    }
    return rbench::RunSolve(argv[1], argv[2], argv[3]);
  } catch (const rbench::InputError& e) {
    std::fprintf(stderr, "rbench_ceres: %s\n", e.what());
    return 2;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "rbench_ceres: internal error: %s\n", e.what());
    return 1;
  }
}
