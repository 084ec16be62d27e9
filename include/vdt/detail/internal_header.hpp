// vdt/detail/internal_header.hpp - refuses direct inclusion of vdt's internal headers.
//
// Every header under vdt/detail/ includes this file first. detail/ is not part of the API: its
// names and files change without notice, so a user who includes one directly gets an error that
// names the public header to use instead. Public headers include vdt/config.hpp (directly or via
// vdt/core/status.hpp) before any detail header, and config.hpp defines VDT_CONFIG_INCLUDED.
// (Eigen guards its src/ headers the same way, with EIGEN_CORE_MODULE_H.)
//
// No include guard on purpose: the check runs at every inclusion.
#ifndef VDT_CONFIG_INCLUDED
#error "vdt/detail/ headers are internal: include a public header (<vdt/core.hpp>, <vdt/io.hpp>, <vdt/nn.hpp>, <vdt/stats.hpp>, <vdt/diffusion.hpp> or <vdt/vdt.hpp>) instead"
#endif
