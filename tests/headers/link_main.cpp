// The header check's program: every public header's C++17 object and the per-module
// instantiate_*.cpp TUs are linked into it (cmake/VdtHeaderCheck.cmake); it only has to link
// and run.
int main() { return 0; }
