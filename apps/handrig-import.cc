#include "triangulation/import_stage.h"

int main(int argc, char** argv) { return handrig::RunImport(argc, argv); }
