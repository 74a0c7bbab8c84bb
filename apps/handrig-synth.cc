#include "capture/synth/synth_session.h"

int main(int argc, char** argv) { return handrig::RunSynth(argc, argv); }
