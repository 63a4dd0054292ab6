//! The user study of the paper's §IV-C (Table IV), as a tool a lab can run: participants
//! rank the clips of several policies per scene in the browser, under blind labels in an
//! order randomised per participant and scene; the report gives the paper's 0–10 scores and
//! the statistics the paper left out.
//!
//! - [`spec`]: `STUDY/study.toml` (scenes, policies, clips and their hashes).
//! - [`db`]: `STUDY/study.sqlite` (participants, the orders shown, rankings, comments).
//! - [`stats`]: Friedman, Wilcoxon signed-rank, Holm, Kendall's W, by hand.
//! - [`report`]: Table IV, the tests, CSV, histogram SVG, HTML.
//! - [`server`]: the participant page, the API, the clips with range requests, the admin page.
//! - [`simulate`]: simulated (synthetic) participants that go through the real API.
//!
//! Rendering the clips (`study make`) lives in the CLI beside `cinedrone film`, whose code it
//! shares; this module never renders.

pub mod db;
pub mod report;
pub mod server;
pub mod simulate;
pub mod spec;
pub mod stats;

use std::net::SocketAddr;

pub use db::Db;
pub use report::Report;
pub use spec::{Study, StudySpec};

/// The tokens a server runs with: the participant token (page, API, clips; carried by the
/// invite URL) and the admin token (the admin page and report).
#[derive(Clone, Debug, PartialEq)]
pub struct Tokens {
    pub participant: String,
    pub admin: String,
}

/// The tokens to serve `db`'s study with: the ones given, else the ones stored in the
/// database by an earlier `serve`, else fresh random ones, which are then stored — so an
/// invite URL keeps working when the server is restarted (participants resume with it).
pub fn resolve_tokens(db: &Db, participant: Option<&str>, admin: Option<&str>) -> Result<Tokens, String> {
    let pick = |given: Option<&str>, key: &str, flag: &str| -> Result<String, String> {
        let t = match given {
            Some(t) => {
                crate::auth::validate_token(t).map_err(|e| format!("{flag}: {e}"))?;
                t.to_string()
            }
            None => match db.meta(key).map_err(|e| e.to_string())? {
                Some(t) => t,
                None => crate::auth::random_token(),
            },
        };
        db.set_meta(key, &t).map_err(|e| e.to_string())?;
        Ok(t)
    };
    let participant = pick(participant, "participant_token", "--token")?;
    let admin = pick(admin, "admin_token", "--admin-token")?;
    if participant == admin {
        return Err("--admin-token: must differ from the participant token (participants must not see the results)".into());
    }
    Ok(Tokens { participant, admin })
}

/// A study server bound to a listener: opens the study (checking its clips' hashes) and its
/// database, and returns the address and the future that serves until it is dropped.
pub struct Server {
    pub addr: SocketAddr,
    pub tokens: Tokens,
    listener: tokio::net::TcpListener,
    app: axum::Router,
}

impl Server {
    /// Opens the study in `dir` and binds `addr` (call inside a tokio runtime), with the
    /// tokens of [`resolve_tokens`] (stored in the database for the next start).
    pub async fn bind(dir: &std::path::Path, addr: SocketAddr, token: Option<&str>, admin_token: Option<&str>) -> Result<Server, String> {
        let study = Study::open(dir, true).map_err(|e| e.to_string())?;
        let db = Db::open(&study.db_path()).map_err(|e| e.to_string())?;
        let tokens = resolve_tokens(&db, token, admin_token)?;
        Server::start(study, db, addr, tokens).await
    }

    /// Like [`Server::bind`] with `tokens` used as they are and not stored: a private server
    /// (the simulator's) leaves the study's invite URL alone.
    pub async fn bind_private(dir: &std::path::Path, addr: SocketAddr, tokens: Tokens) -> Result<Server, String> {
        let study = Study::open(dir, true).map_err(|e| e.to_string())?;
        let db = Db::open(&study.db_path()).map_err(|e| e.to_string())?;
        Server::start(study, db, addr, tokens).await
    }

    async fn start(study: Study, db: Db, addr: SocketAddr, tokens: Tokens) -> Result<Server, String> {
        let listener = tokio::net::TcpListener::bind(addr).await.map_err(|e| format!("--bind {addr}: {e}"))?;
        let addr = listener.local_addr().map_err(|e| e.to_string())?;
        let app = server::router(server::AppState::new(study, db)?, &tokens.participant, &tokens.admin);
        Ok(Server { addr, tokens, listener, app })
    }

    /// The participant invite URL.
    pub fn invite_url(&self) -> String {
        self.invite_urls().swap_remove(0)
    }

    /// Every URL the participants' page can be reached by, the one to send first (more than
    /// one when listening on 0.0.0.0, see [`crate::auth::reachable_urls`]).
    pub fn invite_urls(&self) -> Vec<String> {
        crate::auth::reachable_urls(self.addr, &format!("/?token={}", self.tokens.participant))
    }

    /// The admin URL.
    pub fn admin_url(&self) -> String {
        crate::auth::reachable_urls(self.addr, &format!("/admin?token={}", self.tokens.admin)).swap_remove(0)
    }

    /// Serves until the process ends (or the future is dropped).
    pub async fn run(self) -> std::io::Result<()> {
        crate::serve::serve(self.listener, self.app).await
    }
}

/// The report of the study in `dir` from its database.
pub fn report(dir: &std::path::Path) -> Result<(Study, Report), String> {
    let study = Study::open(dir, false).map_err(|e| e.to_string())?;
    let db = Db::open(&study.db_path()).map_err(|e| e.to_string())?;
    let r = Report::new(&study.spec, &db.participants().map_err(|e| e.to_string())?, &db.rankings().map_err(|e| e.to_string())?);
    Ok((study, r))
}
