#include "capture/record/record_tool.h"

int main(int argc, char** argv) { return handrig::RunRecord(argc, argv); }
