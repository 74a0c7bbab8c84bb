#include "calibration/calibrate.h"

int main(int argc, char** argv) { return handrig::RunCalibrate(argc, argv); }
