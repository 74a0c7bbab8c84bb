#include "triangulation/triangulate_stage.h"

int main(int argc, char** argv) { return handrig::RunTriangulate(argc, argv); }
