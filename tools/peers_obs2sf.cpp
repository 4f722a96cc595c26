// peers_obs2sf: an observation-only MRPT rawlog (what carmen2rawlog writes) as the
// action / sensory-frame pairs rbpf-slam needs (it dereferences the action of every
// step).  Each laser scan becomes one step: the odometry increment since the previous
// scan as a CActionRobotMovement2D (MRPT's default Gaussian motion model), the scan as
// the sensory frame.  Part of tools/peers.py; not part of the package.
//
//   g++ -O2 -std=c++17 peers_obs2sf.cpp $(cflags) -lmrpt-obs -lmrpt-poses ... -o peers_obs2sf
#include <mrpt/obs/CActionCollection.h>
#include <mrpt/obs/CActionRobotMovement2D.h>
#include <mrpt/obs/CObservation2DRangeScan.h>
#include <mrpt/obs/CObservationOdometry.h>
#include <mrpt/obs/CRawlog.h>
#include <mrpt/obs/CSensoryFrame.h>

#include <iostream>

using mrpt::obs::CActionCollection;
using mrpt::obs::CActionRobotMovement2D;
using mrpt::obs::CObservation2DRangeScan;
using mrpt::obs::CObservationOdometry;
using mrpt::obs::CRawlog;
using mrpt::obs::CSensoryFrame;
using mrpt::poses::CPose2D;

int main(int argc, char** argv)
{
	if (argc != 3)
	{
		std::cerr << "usage: peers_obs2sf observations.rawlog pairs.rawlog\n";
		return 2;
	}
	CRawlog in, out;
	if (!in.loadFromRawLogFile(argv[1]))
	{
		std::cerr << "peers_obs2sf: cannot read " << argv[1] << "\n";
		return 1;
	}
	CActionRobotMovement2D::TMotionModelOptions model;  // MRPT's defaults
	CPose2D odometry, previous;
	bool started = false;
	size_t scans = 0;
	for (size_t i = 0; i < in.size(); i++)
	{
		if (in.getType(i) != CRawlog::etObservation) continue;
		auto observation = in.getAsObservation(i);
		if (auto odo = std::dynamic_pointer_cast<CObservationOdometry>(observation))
		{
			odometry = odo->odometry;
			continue;
		}
		auto scan = std::dynamic_pointer_cast<CObservation2DRangeScan>(observation);
		if (!scan) continue;
		CActionRobotMovement2D move;
		move.computeFromOdometry(started ? odometry - previous : CPose2D(), model);
		move.timestamp = scan->timestamp;
		CActionCollection actions;
		actions.insert(move);
		CSensoryFrame frame;
		frame.insert(scan);
		out.insert(actions);
		out.insert(frame);
		previous = odometry;
		started = true;
		scans++;
	}
	if (!out.saveToRawLogFile(argv[2]))
	{
		std::cerr << "peers_obs2sf: cannot write " << argv[2] << "\n";
		return 1;
	}
	std::cout << scans << "\n";
	return 0;
}
