#pragma once
/// The simulated rig draws its random numbers from the estimation library's generator (the study
/// uses the same one): see redlab/estimators/random.hpp for the promise it makes.

#include "redlab/estimators/random.hpp"

namespace redlab::rig {

using redlab::estimators::derive_seed;
using redlab::estimators::mix_seed;
using redlab::estimators::SimRng;

}  // namespace redlab::rig
