#include "redlab/estimators/estimator.hpp"

namespace redlab::estimators {

std::string_view to_string(Status s) {
  switch (s) {
    case Status::kOk:
      return "ok";
    case Status::kNotObservable:
      return "not observable";
    case Status::kNotReady:
      return "not ready";
    case Status::kBadInput:
      return "bad input";
  }
  return "unknown status";
}

}  // namespace redlab::estimators
