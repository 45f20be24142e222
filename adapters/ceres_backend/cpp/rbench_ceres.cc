// rbench_ceres: rbench's Ceres back-end helper.  One call runs one whole method (IRLS with
// a robust loss, GNC-TLS / GNC-GM as an outer loop, or switchable constraints) on one pose
// graph.
//
// Usage
//   rbench_ceres GRAPH.g2o SPEC.json OUT.json   (SPEC "-" reads stdin, OUT "-" stdout)
//   rbench_ceres --eval-loss NAME [ARGS...] -- S1 [S2 ...]
//       prints "rho rho' rho''" (%.17g) per s, from the same loss objects a solve uses
//   rbench_ceres --version
//
// SPEC (JSON; every key but "loss" optional):
//   {"loss": {"name": "huber", "args": [1.345]},   names and units: losses.h
//    "robust": [edge indices, 0-based in file order],   the others get no loss
//    "residual": "g2o" | "log",                      default g2o (pose_graph.h)
//    "strategy": "irls" | "gnc" | "sc",
//    "switches": {"function": "linear" | "sigmoid", "lower": 0, "upper": 1,
//                 "initial": [...], "prior": [...], "information": [...]}
//                 (strategy "sc": one switch per robust edge, in the order of "robust":
//                 a 1-parameter block bounded to [lower, upper] with a prior residual
//                 sqrt(information) (prior - s); Suenderhauf & Protzel, IROS 2012),
//    "gnc": {"loss": "tls" | "gm", "cbar": c, "step": 1.4,
//            "schedule": "restart" | "gtsam" | "warm", "max_outer": 100,
//            "inner_iterations": 3},
//    "solver": {"algorithm": "lm" | "dogleg", "max_iterations": 100,
//               "function_tolerance": 1e-6, "parameter_tolerance": 1e-8,
//               "gradient_tolerance": 1e-10, "max_time_s": null,
//               "initial_trust_region_radius": 1e4, "threads": 1},
//    "fixed": [vertex ids]}       the gauge; absent: the file's FIX lines, else the
//                                  first vertex
// GNC's "inner_iterations" count accepted LM steps (as the NumPy engine's iterations do);
// "max_iterations" is Ceres' max_num_iterations per Solve call (rejected steps included).
// OUT (JSON): ids, poses (rbench order), weights (per edge, file order; 1 off the robust
// set; IRLS: the loss's rho'(s) at the final residual; GNC: the final GNC weights),
// switches (strategy "sc": final switch values; weights are Psi(s)),
// iterations (all Ceres steps of all Solve calls), successful_steps, solves, status (converged | max-iterations | timeout | failed), termination, message,
// solver_time_s (wall time of the Solve calls), total_time_s (the helper's whole run),
// cost (sum 1/2 rho(s) = Ceres' cost = GTSAM's 1/2 convention), initial_cost, gnc, ceres.
// Exit status: 0 when OUT was written (whatever the solve's status), 2 for bad input
// (one line on stderr: "rbench_ceres: path:line: message"), 1 for anything else.
#include <ceres/ceres.h>
#include <ceres/version.h>
#include <glog/logging.h>

#include <nlohmann/json.hpp>

#include <algorithm>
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

struct GncSpec {
  std::string loss = "tls";
  double cbar = 0.0;
  double step = 1.4;
  std::string schedule = "restart";
  int max_outer = 100;
  int inner_iterations = 3;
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
  GncSpec gnc;
  SolverSpec solver;
  bool has_fixed = false;
  std::vector<long long> fixed;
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
            {"loss", "robust", "residual", "strategy", "gnc", "solver", "fixed", "switches"},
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
  if (j.contains("residual")) {
    s.log_residual = String(path, j["residual"], "residual", {"g2o", "log"}) == "log";
  }
  if (j.contains("strategy")) {
    s.strategy = String(path, j["strategy"], "strategy", {"irls", "gnc", "sc"});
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
  if (j.contains("gnc")) {
    const json& g = j["gnc"];
    CheckKeys(path, g, {"loss", "cbar", "step", "schedule", "max_outer", "inner_iterations"},
              "'gnc'");
    if (g.contains("loss")) s.gnc.loss = String(path, g["loss"], "gnc.loss", {"tls", "gm"});
    if (g.contains("cbar")) s.gnc.cbar = Positive(path, g["cbar"], "gnc.cbar");
    if (g.contains("step")) s.gnc.step = Positive(path, g["step"], "gnc.step");
    if (g.contains("schedule")) {
      s.gnc.schedule = String(path, g["schedule"], "gnc.schedule", {"restart", "gtsam", "warm"});
    }
    if (g.contains("max_outer")) s.gnc.max_outer = Count(path, g["max_outer"], "gnc.max_outer");
    if (g.contains("inner_iterations")) {
      s.gnc.inner_iterations = Count(path, g["inner_iterations"], "gnc.inner_iterations");
    }
  }
  if (s.strategy == "sc") {
    const size_t k = s.robust.size();
    if (s.switches.initial.size() != k || s.switches.prior.size() != k ||
        s.switches.information.size() != k) {
      SpecError(path, "'switches' lists need one value per robust edge");
    }
  }
  if (s.strategy == "gnc") {
    if (!(s.gnc.cbar > 0.0)) SpecError(path, "GNC needs 'gnc.cbar' (sigma units)");
    if (!(s.gnc.step > 1.0)) SpecError(path, "'gnc.step' must be > 1");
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
// The pose graph as a ceres::Problem.  Robust edges get either the spec's loss (IRLS) or a
// WeightLoss whose weight the GNC loop sets; the others get no loss.  A GNC edge of weight
// exactly 0 is removed from the problem (and added back when its weight turns positive):
// it contributes nothing, but left in place it stays in the sparsity structure, and at
// 50 % random outliers the fill-in of the Cholesky factor then makes every iteration ~10x
// slower (the NumPy engine likewise drops inactive edges from its pattern).
class GraphProblem {
 public:
  GraphProblem(PoseGraph& g, const Spec& spec, bool gnc) : g_(g), spec_(spec) {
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
    const int m = static_cast<int>(g.edges.size());
    robust_.assign(m, false);
    for (long long k : spec.robust) {
      if (k < 0 || k >= m) {
        throw InputError("spec: robust edge index " + std::to_string(k) + " outside 0.." +
                         std::to_string(m - 1));
      }
      robust_[k] = true;
    }
    if (!gnc && spec.loss_name != "trivial") loss_ = MakeLoss(spec.loss_name, spec.loss_args);
    gnc_loss_.resize(m);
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
        problem_->SetParameterLowerBound(sw, 0, spec.switches.lower);
        problem_->SetParameterUpperBound(sw, 0, spec.switches.upper);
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
      if (robust_[e]) {
        if (gnc) {
          gnc_loss_[e] = std::make_unique<WeightLoss>(1.0);
          loss = gnc_loss_[e].get();
        } else {
          loss = loss_.get();
        }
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

  const std::vector<bool>& robust() const { return robust_; }
  const std::vector<long long>& fixed() const { return fixed_; }
  int n_edges() const { return static_cast<int>(g_.edges.size()); }

  void SetWeights(const std::vector<double>& w) {
    for (int e = 0; e < n_edges(); ++e) {
      if (!gnc_loss_[e]) continue;
      gnc_loss_[e]->set_weight(w[e]);
      if (w[e] == 0.0 && blocks_[e] != nullptr) {
        problem_->RemoveResidualBlock(blocks_[e]);
        blocks_[e] = nullptr;
      } else if (w[e] != 0.0 && blocks_[e] == nullptr) {
        const Edge& ed = g_.edges[e];
        blocks_[e] = problem_->AddResidualBlock(costs_[e].get(), gnc_loss_[e].get(),
                                                g_.poses[ed.i].data(), g_.poses[ed.j].data());
      }
    }
  }

  // Edges currently in the problem (GNC drops weight-0 edges).
  int active_edges() const {
    int n = 0;
    for (auto* b : blocks_) n += b != nullptr;
    return n;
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
  std::unique_ptr<ceres::LossFunction> loss_;
  std::vector<std::unique_ptr<WeightLoss>> gnc_loss_;
  std::vector<std::unique_ptr<ceres::CostFunction>> costs_;
  std::vector<ceres::ResidualBlockId> blocks_;  // nullptr: removed (GNC weight 0)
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
  double time_s = 0.0;
  Status status = Status::kFailed;
  std::string termination;
};

// Stops a solve after `cap` successful steps.  GNC's capped inner solves count accepted
// LM steps, as the NumPy engine does (its iterations retry a rejected step inside the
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

class Runner {
 public:
  Runner(GraphProblem& gp, const SolverSpec& o) : gp_(gp), o_(o), t0_(Clock::now()) {}

  // One ceres::Solve from the current poses within the time left of the spec's budget:
  // `successful_cap` <= 0: up to the spec's max_iterations (Ceres counts rejected steps);
  // otherwise until `successful_cap` accepted steps, max_iterations bounding all steps.
  SolveStats Solve(int successful_cap) {
    SolveStats st;
    ceres::Solver::Options opt;
    opt.linear_solver_type = ceres::SPARSE_NORMAL_CHOLESKY;
    opt.sparse_linear_algebra_library_type = ceres::SUITE_SPARSE;
    opt.trust_region_strategy_type =
        o_.algorithm == "dogleg" ? ceres::DOGLEG : ceres::LEVENBERG_MARQUARDT;
    opt.max_num_iterations = o_.max_iterations;
    SuccessfulStepCap stop(successful_cap);
    if (successful_cap > 0) opt.callbacks.push_back(&stop);
    opt.function_tolerance = o_.function_tolerance;
    double unused;
    MixtureCostTolerance mixture(gp_, o_.function_tolerance);
    if (gp_.MixtureConstant(&unused)) {  // max-mixture: its own relative-cost test
      opt.function_tolerance = 0.0;
      opt.update_state_every_iteration = true;
      opt.callbacks.push_back(&mixture);
    }
    opt.parameter_tolerance = o_.parameter_tolerance;
    opt.gradient_tolerance = o_.gradient_tolerance;
    opt.initial_trust_region_radius = o_.initial_trust_region_radius;
    opt.num_threads = o_.threads;
    opt.logging_type = ceres::SILENT;
    opt.minimizer_progress_to_stdout = false;
    if (o_.max_time_s > 0.0) {
      const double left = o_.max_time_s - Seconds(t0_, Clock::now());
      if (left <= 0.0) {
        st.status = Status::kTimeout;
        st.termination = "NO_CONVERGENCE: time budget used up before this solve";
        return st;
      }
      opt.max_solver_time_in_seconds = left;
    }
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
  GraphProblem& gp_;
  const SolverSpec& o_;
  Clock::time_point t0_;
  int iterations_ = 0, solves_ = 0, successful_ = 0;
  double time_s_ = 0.0;
  SolveStats last_;
};

// GNC (Yang et al. RA-L 2020), the formulas of rbench/gnc.py.
constexpr double kMuMin = 1e-6;
constexpr double kWeightsTol = 1e-4;
constexpr double kCostTol = 1e-5;

bool InitialMu(const std::string& loss, const std::vector<double>& x2, double cbar2,
               double* mu) {
  if (x2.empty()) return false;
  if (loss == "tls") {
    bool any = false;
    double best = std::numeric_limits<double>::infinity();
    for (double v : x2) {
      if (v > 0.5 * cbar2) {
        any = true;
        best = std::min(best, cbar2 / (2.0 * v - cbar2));
      }
    }
    if (!any) return false;
    *mu = std::max(kMuMin, best);
    return true;
  }
  double mx = 0.0;
  for (double v : x2) mx = std::max(mx, v);
  *mu = std::max(1.0, 2.0 * mx / cbar2);
  return true;
}

double GncWeight(const std::string& loss, double x2, double mu, double cbar2) {
  if (loss == "tls") {
    const double lo = mu / (mu + 1.0) * cbar2, hi = (mu + 1.0) / mu * cbar2;
    if (x2 <= lo) return 1.0;
    if (x2 >= hi) return 0.0;
    const double w = std::sqrt(cbar2 * mu * (mu + 1.0) / x2) - mu;
    return std::min(1.0, std::max(0.0, w));
  }
  const double a = mu * cbar2;
  const double t = a / (x2 + a);
  return t * t;
}

// GNC weights at the current poses (1 on the edges not robustified), set on the problem.
std::vector<double> SetGncWeights(GraphProblem& gp, const std::string& loss, double mu,
                                  double cbar2) {
  const std::vector<double> s = gp.SquaredResiduals();
  const std::vector<bool>& robust = gp.robust();
  std::vector<double> w(s.size(), 1.0);
  for (size_t e = 0; e < s.size(); ++e) {
    if (robust[e]) w[e] = GncWeight(loss, s[e], mu, cbar2);
  }
  gp.SetWeights(w);
  return w;
}

struct Outcome {
  Status status = Status::kFailed;
  std::string message;
  std::vector<double> weights;
  double cost = 0.0;
  int outer = 0;
  double mu = std::numeric_limits<double>::quiet_NaN();
};

// One solve: IRLS with the spec's loss, or switchable constraints (`switchable`).
Outcome RunIrls(GraphProblem& gp, Runner& run, bool switchable) {
  Outcome out;
  const SolveStats st = run.Solve(0);
  out.status = st.status;
  out.message = st.termination;
  if (switchable) {
    gp.SwitchRows(gp.SquaredResiduals(), &out.weights, &out.cost);
  } else {
    gp.IrlsRows(gp.SquaredResiduals(), &out.weights, &out.cost);
  }
  return out;
}

// rbench.gnc.run_gtsam: GncOptimizer::optimize (GTSAM 4.3.0) around Ceres' LM.  mu0 from
// every edge's residual at the initial values (TLS: -1 when none exceeds cbar2/2; GM not
// clamped to 1), the least-squares cost as the first prev_cost, cost 1/2 sum w x2, the
// stop tests in GTSAM's order: relative cost change, binary weights, GM's mu = 1.
Outcome RunGncGtsam(GraphProblem& gp, Runner& run, PoseGraph& g, const GncSpec& spec) {
  Outcome out;
  const int m = gp.n_edges();
  const double cbar2 = spec.cbar * spec.cbar;
  const std::vector<bool>& robust = gp.robust();
  const std::vector<std::vector<double>> start = g.poses;
  auto weighted_half = [&](const std::vector<double>& w) {
    const std::vector<double> s = gp.SquaredResiduals();
    double c = 0.0;
    for (int e = 0; e < m; ++e) c += w[e] * s[e];
    return 0.5 * c;
  };
  double mu = spec.loss == "tls" ? std::numeric_limits<double>::infinity() : 0.0;
  for (double v : gp.SquaredResiduals()) {
    if (spec.loss != "tls") mu = std::max(mu, 2.0 * v / cbar2);
    else if (2.0 * v - cbar2 > 0.0) mu = std::min(mu, cbar2 / (2.0 * v - cbar2));
  }
  if (spec.loss == "tls") mu = std::isinf(mu) ? -1.0 : std::max(kMuMin, mu);
  std::vector<double> w(m, 1.0);
  gp.SetWeights(w);
  const SolveStats base = run.Solve(0);
  double prev_cost = weighted_half(w);
  out.weights = w;
  out.cost = prev_cost;
  out.status = base.status;
  out.message = "GNC least-squares start: " + base.termination;
  const bool any_robust = std::find(robust.begin(), robust.end(), true) != robust.end();
  if (base.status == Status::kFailed || base.status == Status::kTimeout || mu <= 0.0 ||
      !any_robust) {
    return out;
  }
  out.status = Status::kMaxIterations;
  out.message = "reached " + std::to_string(spec.max_outer) + " GNC iterations";
  int outer = 0;
  for (outer = 1; outer <= spec.max_outer; ++outer) {
    w = SetGncWeights(gp, spec.loss, mu, cbar2);
    for (size_t v = 0; v < g.poses.size(); ++v) g.poses[v] = start[v];  // same addresses
    const SolveStats st = run.Solve(0);
    if (st.status == Status::kFailed || st.status == Status::kTimeout) {
      out.status = st.status;
      out.message = "GNC inner solve: " + st.termination;
      break;
    }
    const double cost = weighted_half(w);
    bool binary = true;
    for (int e = 0; e < m; ++e) {
      if (!(w[e] <= kWeightsTol || w[e] >= 1.0 - kWeightsTol)) binary = false;
    }
    if (std::abs(cost - prev_cost) / std::max(prev_cost, 1e-7) < kCostTol) {
      out.status = Status::kConverged;
      out.message = "GNC weighted cost converged";
      break;
    }
    if (spec.loss == "tls" && binary) {
      out.status = Status::kConverged;
      out.message = "GNC weights converged";
      break;
    }
    if (spec.loss != "tls" && std::abs(mu - 1.0) < 1e-9) {
      out.status = Status::kConverged;
      out.message = "GNC control parameter reached 1";
      break;
    }
    mu = spec.loss == "tls" ? mu * spec.step : std::max(1.0, mu / spec.step);
    prev_cost = cost;
  }
  out.outer = std::min(outer, spec.max_outer);
  out.weights = w;
  out.mu = mu;
  out.cost = weighted_half(w);
  return out;
}

Outcome RunGnc(GraphProblem& gp, Runner& run, PoseGraph& g, const GncSpec& spec) {
  Outcome out;
  if (spec.schedule == "gtsam") return RunGncGtsam(gp, run, g, spec);
  const int m = gp.n_edges();
  const double cbar2 = spec.cbar * spec.cbar;
  const std::vector<bool>& robust = gp.robust();
  const std::vector<std::vector<double>> start = g.poses;
  auto restore = [&](const std::vector<std::vector<double>>& src) {
    for (size_t v = 0; v < g.poses.size(); ++v) g.poses[v] = src[v];  // same addresses
  };
  auto robust_x2 = [&](const std::vector<double>& s) {
    std::vector<double> r;
    for (int e = 0; e < m; ++e) if (robust[e]) r.push_back(s[e]);
    return r;
  };
  auto weighted = [&](const std::vector<double>& w) {
    const std::vector<double> s = gp.SquaredResiduals();
    double c = 0.0;
    for (int e = 0; e < m; ++e) c += w[e] * s[e];
    return c;
  };
  std::vector<double> w(m, 1.0);
  double mu = 0.0;
  const bool have_mu = InitialMu(spec.loss, robust_x2(gp.SquaredResiduals()), cbar2, &mu);
  if (!have_mu) {
    gp.SetWeights(w);
    const SolveStats base = run.Solve(0);
    // every residual already inside the threshold
    out.status = base.status;
    out.message = "GNC: no residual above the threshold; least squares: " + base.termination;
    out.weights = w;
    out.cost = 0.5 * weighted(w);
    out.outer = 0;
    return out;
  }
  double prev_cost = std::numeric_limits<double>::infinity();
  out.status = Status::kMaxIterations;
  out.message = "reached " + std::to_string(spec.max_outer) + " GNC iterations";
  int outer = 0;
  for (outer = 1; outer <= spec.max_outer; ++outer) {
    w = SetGncWeights(gp, spec.loss, mu, cbar2);
    if (spec.schedule != "warm") restore(start);
    const SolveStats st = run.Solve(spec.inner_iterations);
    if (st.status == Status::kFailed || st.status == Status::kTimeout) {
      out.status = st.status;
      out.message = "GNC inner solve: " + st.termination;
      break;
    }
    const double cost = weighted(w);
    bool binary = true;
    for (int e = 0; e < m; ++e) {
      if (robust[e] && !(w[e] <= kWeightsTol || w[e] >= 1.0 - kWeightsTol)) binary = false;
    }
    if (spec.loss == "tls" ? binary : mu <= 1.0) {
      out.status = Status::kConverged;
      out.message = "GNC weights converged";
      break;
    }
    if (std::isfinite(prev_cost) &&
        std::abs(prev_cost - cost) <= kCostTol * std::max(cost, 1e-300)) {
      out.status = Status::kConverged;
      out.message = "GNC weighted cost converged";
      break;
    }
    prev_cost = cost;
    mu = spec.loss == "tls" ? mu * spec.step : std::max(1.0, mu / spec.step);
  }
  out.outer = std::min(outer, spec.max_outer);
  if (out.status == Status::kConverged) {
    const SolveStats fin = run.Solve(0);  // from the last estimate, final weights
    if (fin.status == Status::kTimeout || fin.status == Status::kFailed) {
      out.status = fin.status;
      out.message = "GNC final solve: " + fin.termination;
    }
  }
  out.weights = w;
  out.mu = mu;
  out.cost = 0.5 * weighted(w);
  return out;
}

// ----------------------------------------------------------------------------- output
json PosesJson(const PoseGraph& g) {
  json poses = json::array();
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

int RunSolve(const std::string& graph_path, const std::string& spec_path,
             const std::string& out_path) {
  const auto t0 = Clock::now();
  Spec spec = ParseSpec(spec_path);
  PoseGraph g = ReadG2o(graph_path);
  const bool gnc = spec.strategy == "gnc", sc = spec.strategy == "sc";
  GraphProblem gp(g, spec, gnc);
  double initial_cost = 0.0;
  {
    std::vector<double> w;
    if (gnc) {
      for (double v : gp.SquaredResiduals()) initial_cost += 0.5 * v;
    } else if (sc) {
      gp.SwitchRows(gp.SquaredResiduals(), &w, &initial_cost);
    } else {
      gp.IrlsRows(gp.SquaredResiduals(), &w, &initial_cost);
    }
  }
  Runner run(gp, spec.solver);
  const Outcome res = gnc ? RunGnc(gp, run, g, spec.gnc) : RunIrls(gp, run, sc);
  json out;
  out["ids"] = g.ids;
  out["poses"] = PosesJson(g);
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
  if (sc) out["switches"] = gp.switches();
  if (gnc) {
    out["gnc"] = {{"outer_iterations", res.outer}, {"mu_final", Num(res.mu)},
                  {"schedule", spec.gnc.schedule}, {"loss", spec.gnc.loss},
                  {"active_edges", gp.active_edges()}};
  }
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
      std::printf("rbench_ceres 1 ceres %s\n", CERES_VERSION_STRING);
      return 0;
    }
    if (argc >= 2 && std::string(argv[1]) == "--eval-loss") return rbench::EvalLoss(argc, argv);
    if (argc != 4) {
      std::fprintf(stderr,
                   "usage: rbench_ceres GRAPH.g2o SPEC.json OUT.json | --eval-loss NAME "
                   "[ARGS...] -- S1 [S2 ...] | --version\n");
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
