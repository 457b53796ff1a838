#include "redlab/rig/sample_tap.hpp"

namespace redlab::rig {

// The raw sets' taps are compiled once, here.
template class Tap<daq::RawSample, 16'384>;
template class Taps<SampleTap>;

}  // namespace redlab::rig
