#include "core/catalog_tool.h"

int main(int argc, char** argv) { return handrig::RunCatalog(argc, argv); }
