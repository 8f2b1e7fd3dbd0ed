//! `fedaif team`: start the world and N robot processes, wait for them, stop them all.
