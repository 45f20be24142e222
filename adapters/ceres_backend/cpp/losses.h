// Robust losses of rbench's Ceres helper, by the names rbench.mapping gives them.
//
// Ceres' convention: the cost of a residual block is 1/2 rho(s), s = |f|^2, and Evaluate
// fills rho[0..2] = rho(s), rho'(s), rho''(s) with rho(s) = s for least squares.  This is
// exactly rbench's canonical s-convention (rbench/kernels.py), so a loss written here
// returns the canonical rows.  The helper's residuals are whitened, so s = x^2 and the
// thresholds are in sigma units (kernel-conventions.md P10).
//
// * Ceres' own classes (argument units as rbench.mapping states them): trivial,
//   huber(a = k), soft_l1(a = k), cauchy(a = k), arctan(a = k^2), tukey(a = k),
//   tolerant(a = k^2, b = beta).
// * Written here, canonical formulas with one scaling wrapper
//   rho_k(s) = q rho_1(s/q), rho'_k = rho'_1(s/q), rho''_k = rho''_1(s/q)/q with q = k^2
//   (q = Phi for dcs): geman_mcclure(k), welsch(k), fair(k), dcs(Phi), tls(cbar),
//   l2_deadzone(k).  The operations mirror rbench/kernels.py term by term.
// * WeightLoss(w): rho = w s (GNC's fixed weights; w may be 0).
// * max_mixture(w, d): max-mixture (Olson & Agarwal, RSS 2012) of the inlier component and
//   a null hypothesis of information w Omega, equal mixture weights, as
//   rbench/switchable.py's mm_rho: rho = min(s, w s - d ln w), the inlier branch up to the
//   crossover s = -d ln w / (1 - w) inclusive; rho'' = 0, so Ceres applies the chosen
//   component's information exactly.  Constant(s) is the chosen component's -d ln w term,
//   left out of the stopping test's reference cost.
#pragma once

#include <ceres/loss_function.h>

#include <algorithm>
#include <cfloat>
#include <cmath>
#include <memory>
#include <stdexcept>
#include <string>
#include <vector>

namespace rbench {

// Base of the helper-written losses: the canonical scaling wrapper around a unit loss.
class ScaledUnitLoss : public ceres::LossFunction {
 public:
  explicit ScaledUnitLoss(double q) : q_(q) {}
  void Evaluate(double s, double rho[3]) const final {
    Unit(s / q_, rho);
    rho[0] *= q_;
    rho[2] /= q_;
  }

 protected:
  // rho_1(u), rho_1'(u), rho_1''(u) of the unit-threshold loss.
  virtual void Unit(double u, double out[3]) const = 0;

 private:
  double q_;
};

class GemanMcClureLoss final : public ScaledUnitLoss {  // rho_1 = u/(1+u)
 public:
  using ScaledUnitLoss::ScaledUnitLoss;

 protected:
  void Unit(double u, double out[3]) const override {
    const double t = 1.0 / (1.0 + u);
    out[0] = u * t;
    out[1] = t * t;
    out[2] = -2.0 * t * t * t;
  }
};

class WelschLoss final : public ScaledUnitLoss {  // rho_1 = 1 - exp(-u)
 public:
  using ScaledUnitLoss::ScaledUnitLoss;

 protected:
  void Unit(double u, double out[3]) const override {
    out[0] = -std::expm1(-u);
    const double e = std::exp(-u);
    out[1] = e;
    out[2] = -e;
  }
};

// rho_1 = 2(sqrt(u) - ln(1 + sqrt(u))); rho'' is singular at 0 and is evaluated at
// max(u, DBL_MIN) as rbench/kernels.py does (finite, so rho'' s -> 0).
class FairLoss final : public ScaledUnitLoss {
 public:
  using ScaledUnitLoss::ScaledUnitLoss;

 protected:
  void Unit(double u, double out[3]) const override {
    const double r = std::sqrt(u);
    out[0] = 2.0 * (r - std::log1p(r));
    const double t = 1.0 / (1.0 + r);
    out[1] = t;
    out[2] = -0.5 * t * t / std::sqrt(std::max(u, DBL_MIN));
  }
};

// rho_1 = u (u <= 1), 3 - 4/(1+u) (u > 1); the boundary belongs to the inner branch.
class DcsLoss final : public ScaledUnitLoss {
 public:
  using ScaledUnitLoss::ScaledUnitLoss;

 protected:
  void Unit(double u, double out[3]) const override {
    if (u <= 1.0) {
      out[0] = u, out[1] = 1.0, out[2] = 0.0;
      return;
    }
    const double t = 1.0 / (1.0 + u);
    out[0] = 3.0 - 4.0 * t;
    out[1] = 4.0 * t * t;
    out[2] = -8.0 * t * t * t;
  }
};

// rho_1 = min(u, 1), inclusive: u = 1 (x = cbar) is an inlier.
class TlsLoss final : public ScaledUnitLoss {
 public:
  using ScaledUnitLoss::ScaledUnitLoss;

 protected:
  void Unit(double u, double out[3]) const override {
    const bool inner = u <= 1.0;
    out[0] = inner ? u : 1.0;
    out[1] = inner ? 1.0 : 0.0;
    out[2] = 0.0;
  }
};

// rho_1 = (max(0, sqrt(u) - 1))^2.  rho'' > 0 outside the dead zone, so Ceres applies its
// second-order (Triggs) correction there, as for TolerantLoss (kernel-conventions.md P12).
class L2DeadZoneLoss final : public ScaledUnitLoss {
 public:
  using ScaledUnitLoss::ScaledUnitLoss;

 protected:
  void Unit(double u, double out[3]) const override {
    const bool inner = u <= 1.0;
    const double r = std::sqrt(std::max(u, 1.0));
    const double d = r - 1.0;
    out[0] = d * d;
    out[1] = inner ? 0.0 : d / r;
    out[2] = inner ? 0.0 : 0.5 / (r * r * r);
  }
};

// GNC's fixed weight: rho = w s.  Ceres' Corrector accepts rho' = 0 when rho'' = 0.
class WeightLoss final : public ceres::LossFunction {
 public:
  explicit WeightLoss(double w = 1.0) : w_(w) {}
  void Evaluate(double s, double rho[3]) const override {
    rho[0] = w_ * s;
    rho[1] = w_;
    rho[2] = 0.0;
  }
  void set_weight(double w) { w_ = w; }
  double weight() const { return w_; }

 private:
  double w_;
};

class MaxMixtureLoss final : public ceres::LossFunction {
 public:
  MaxMixtureLoss(double w, double dof)
      : w_(w), offset_(-dof * std::log(w)), crossover_(-dof * std::log(w) / (1.0 - w)) {}
  void Evaluate(double s, double rho[3]) const override {
    const bool null = s > crossover_;
    rho[0] = null ? w_ * s + offset_ : s;
    rho[1] = null ? w_ : 1.0;
    rho[2] = 0.0;
  }
  // The chosen component's constant (-d ln w for the null hypothesis, 0 for the inlier):
  // the stopping test compares decreases with the cost without it (rbench/switchable.py,
  // "Stopping rule").
  double Constant(double s) const { return s > crossover_ ? offset_ : 0.0; }

 private:
  double w_, offset_, crossover_;
};

inline const std::vector<std::string>& LossNames() {
  static const std::vector<std::string> names = {
      "trivial", "huber",         "soft_l1", "cauchy", "arctan", "tukey", "tolerant",
      "geman_mcclure", "welsch", "fair",    "dcs",    "tls",    "l2_deadzone",
      "max_mixture"};
  return names;
}

inline bool IsBuiltinLoss(const std::string& name) {
  return name == "trivial" || name == "huber" || name == "soft_l1" || name == "cauchy" ||
         name == "arctan" || name == "tukey" || name == "tolerant";
}

// The loss called `name` with `args` (units as in the file comment).  Throws
// std::invalid_argument for an unknown name, a wrong number of arguments or a
// non-positive / non-finite argument.  "trivial" returns a ceres::TrivialLoss.
inline std::unique_ptr<ceres::LossFunction> MakeLoss(const std::string& name,
                                                     const std::vector<double>& args) {
  const bool known =
      std::find(LossNames().begin(), LossNames().end(), name) != LossNames().end();
  if (!known) {
    std::string all;
    for (const auto& n : LossNames()) all += (all.empty() ? "" : ", ") + n;
    throw std::invalid_argument("unknown loss '" + name + "' (known: " + all + ")");
  }
  const size_t want =
      name == "trivial" ? 0 : (name == "tolerant" || name == "max_mixture" ? 2 : 1);
  if (args.size() != want) {
    throw std::invalid_argument("loss '" + name + "' takes " + std::to_string(want) +
                                " argument(s), got " + std::to_string(args.size()));
  }
  for (double a : args) {
    if (!(std::isfinite(a) && a > 0.0)) {
      throw std::invalid_argument("loss '" + name +
                                  "': arguments must be finite and > 0");
    }
  }
  if (name == "trivial") return std::make_unique<ceres::TrivialLoss>();
  if (name == "max_mixture") {
    if (!(args[0] < 1.0)) throw std::invalid_argument("loss 'max_mixture': w must be < 1");
    return std::make_unique<MaxMixtureLoss>(args[0], args[1]);
  }
  const double a = args[0];
  if (name == "huber") return std::make_unique<ceres::HuberLoss>(a);
  if (name == "soft_l1") return std::make_unique<ceres::SoftLOneLoss>(a);
  if (name == "cauchy") return std::make_unique<ceres::CauchyLoss>(a);
  if (name == "arctan") return std::make_unique<ceres::ArctanLoss>(a);
  if (name == "tukey") return std::make_unique<ceres::TukeyLoss>(a);
  if (name == "tolerant") return std::make_unique<ceres::TolerantLoss>(a, args[1]);
  if (name == "geman_mcclure") return std::make_unique<GemanMcClureLoss>(a * a);
  if (name == "welsch") return std::make_unique<WelschLoss>(a * a);
  if (name == "fair") return std::make_unique<FairLoss>(a * a);
  if (name == "dcs") return std::make_unique<DcsLoss>(a);  // Phi: squared units
  if (name == "tls") return std::make_unique<TlsLoss>(a * a);
  return std::make_unique<L2DeadZoneLoss>(a * a);  // l2_deadzone
}

}  // namespace rbench
