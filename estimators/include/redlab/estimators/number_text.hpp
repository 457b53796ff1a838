#pragma once
/// The one formatter of floating-point numbers for RedLab's messages, tables and files: every
/// error message that quotes a value, and every number written as text, goes through it.

#include <string>

namespace redlab::estimators {

/// The shortest decimal text that reads back (std::from_chars, std::strtod) as exactly `x`, as
/// std::to_chars(double) writes it: fixed or scientific, whichever is shorter, fixed on a tie.
/// 0.1 → "0.1", 30 → "30", 0.001 → "0.001", 1e-4 → "1e-04", 1e5 → "1e+05", -0.0 → "-0". Never
/// pads or rounds, so a value quoted in a message is the value that was refused (std::to_string
/// wrote "0.000000" for 1e-7). Non-finite values give "nan" (whatever the sign bit), "inf" and
/// "-inf". Locale-independent; allocates only the returned string.
std::string number_text(double x);

}  // namespace redlab::estimators
