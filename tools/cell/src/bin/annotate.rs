//! `pp-annotate`: the object-point annotation page, on loopback.
//!
//!   pp-annotate --task bread_on_plate --calibration calibration.json \
//!       --view cam_left=cam_left.png --view cam_right=cam_right.png --out annotation.json \
//!       [--load annotation.json] [--port 8765]
//!
//! Prints the page's address, then serves it until Ctrl-C. Exit status 2, one line: a bad
//! calibration, image or annotation to load.

#![forbid(unsafe_code)]

use std::net::TcpListener;
use std::path::PathBuf;

use clap::Parser;
use pp_cell::annotate::Session;

#[derive(Parser)]
#[command(
    name = "pp-annotate",
    about = "Mark a task's object points on the reference views"
)]
struct Args {
    #[arg(long)]
    task: String,
    #[arg(long)]
    calibration: PathBuf,
    /// `<camera>=<image.png>`, once per view.
    #[arg(long = "view", required = true)]
    views: Vec<String>,
    /// The annotation file to write.
    #[arg(long)]
    out: PathBuf,
    /// An annotation to edit.
    #[arg(long)]
    load: Option<PathBuf>,
    /// 0: any free port.
    #[arg(long, default_value_t = 8765)]
    port: u16,
}

fn main() {
    let args = Args::parse();
    let session = (|| {
        let mut views = Vec::new();
        for v in &args.views {
            let (name, image) = v
                .split_once('=')
                .ok_or_else(|| format!("--view {v:?}: expected <camera>=<image>"))?;
            views.push((name.to_owned(), PathBuf::from(image)));
        }
        let session = Session::new(
            &args.task,
            &args.calibration,
            &views,
            &args.out,
            args.load.as_deref(),
        )?;
        // Loopback only: the page writes files.
        let listener = TcpListener::bind(("127.0.0.1", args.port))
            .map_err(|e| format!("port {}: {e}", args.port))?;
        Ok::<_, String>((session, listener))
    })();
    match session {
        Ok((session, listener)) => {
            let port = listener.local_addr().map(|a| a.port()).unwrap_or(args.port);
            let door = match pp_cell::local_server::Door::new(port) {
                Ok(d) => d,
                Err(e) => {
                    eprintln!("error: pp-annotate: no random token: {e}");
                    std::process::exit(2);
                }
            };
            // The token is the page's key: only who sees this line opens it.
            println!(
                "pp-annotate: open {} (saves {})",
                door.address(),
                args.out.display()
            );
            pp_cell::annotate::serve(session, listener, door);
        }
        Err(e) => {
            eprintln!("error: pp-annotate: {e}");
            std::process::exit(2);
        }
    }
}
