// zorder — everything public in one include.
#pragma once

#include "zorder/bvh.hpp"
#include "zorder/exec.hpp"
#include "zorder/buffer.hpp"
