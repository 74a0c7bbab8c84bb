#include "fitting/fit_stage.h"

int main(int argc, char** argv) { return handrig::RunFit(argc, argv); }
