#include "generation/generate_stage.h"

int main(int argc, char** argv) { return handrig::RunGenerate(argc, argv); }
