#pragma once
// The plots' series colours, shared by the VTK drawing (line_plot.cpp) and the build without it
// (drawing_not_built.cpp), so series_colour() is the same in both.

#include <array>

#include "redlab/gui/line_plot.hpp"

namespace redlab::gui {

// Okabe & Ito (2008), "Color Universal Design", ordered for lines on white: the pale yellow
// and black come last (black would be taken for text, yellow is faint on white).
inline constexpr std::array<Rgb, 8> kPalette{{
    {0, 114, 178},    // blue
    {213, 94, 0},     // vermillion
    {0, 158, 115},    // bluish green
    {204, 121, 167},  // reddish purple
    {230, 159, 0},    // orange
    {86, 180, 233},   // sky blue
    {240, 228, 66},   // yellow
    {0, 0, 0},        // black
}};

}  // namespace redlab::gui
