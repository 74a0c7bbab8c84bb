#include "annotator/annotate_app.h"

int main(int argc, char** argv) { return handrig::RunAnnotate(argc, argv); }
